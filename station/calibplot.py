"""The picture of a calibration report (`vtrack calibrate --plot`): the virtual robot against the radius,
the latency fit and the standstill histograms."""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.errors import EXIT_ERROR, CliError

_COLOURS = {"ccw": "tab:blue", "cw": "tab:orange"}


def plot_report(report: dict[str, Any], path: str) -> None:
    """Draw the report into a PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    (tread_ax, centre_ax, latency_ax), (gyro_ax, accel_ax, text_ax) = axes
    for direction, colour in _COLOURS.items():
        rows = [r for r in report["virtual_robot"]
                if r["direction"] == direction and r["tread_m"] is not None]
        if not rows:
            continue
        radius = np.array([r["radius_m"] for r in rows])
        for ax, key, marker, label in ((tread_ax, "tread_m", "o", "T'"), (centre_ax, "x_m", "o", "x_o'"),
                                       (centre_ax, "y_m", "s", "y_o'")):
            values = np.array([r[key] for r in rows])
            spread = np.array([r["spread"][key] for r in rows])
            ax.errorbar(radius, values, yerr=spread, color=colour, marker=marker, capsize=4,
                        linestyle="-" if key != "y_m" else "--", label=f"{label} {direction}")
            bad = [r["reliable"] is False for r in rows]
            if any(bad):
                ax.scatter(radius[bad], values[bad], s=160, facecolors="none", edgecolors="red")
    tread_ax.set(title="virtual tread T' per radius (spread: 1 sigma)", xlabel="commanded radius (m)",
                 ylabel="T' (m)")
    centre_ax.set(title="virtual centre O' per radius", xlabel="commanded radius (m)", ylabel="m")
    for ax in (tread_ax, centre_ax):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fits = report["fits"]
    costs = fits.get("pose_latency_costs")
    if costs:
        lags = 1e3 * 0.001 * np.arange(len(costs))
        latency_ax.plot(lags, np.sqrt(costs), color="tab:green")
        if report["pose_latency_s"] is not None:
            latency_ax.axvline(1e3 * report["pose_latency_s"], color="k", linestyle=":",
                               label=f"latency {1e3 * report['pose_latency_s']:.1f} ms")
        latency_ax.legend(fontsize=8)
    latency_ax.set(title="localiser latency: pose fixes vs integrated gyro", xlabel="assumed delay (ms)",
                   ylabel="heading residual RMS (rad)")
    latency_ax.grid(alpha=0.3)
    standstill = fits.get("standstill") or {}
    for ax, key, unit in ((gyro_ax, "gyro", "rad/s"), (accel_ax, "accel_z", "m/s^2")):
        values = standstill.get(key) or []
        if values:
            ax.hist(values, bins=40, color="tab:gray")
            ax.axvline(float(np.mean(values)), color="k", linestyle=":",
                       label=f"mean {np.mean(values):.4f}, sigma {np.std(values):.4f}")
            ax.legend(fontsize=8)
        ax.set(title=f"standstill: {'gyro yaw rate' if key == 'gyro' else 'accelerometer z'}",
               xlabel=unit, ylabel="samples")
    text_ax.axis("off")
    lines = [f"vehicle {report.get('vehicle_id', '?')}",
             f"gyro bias {report['gyro_bias_rad_s'] or 0:.5f} rad/s",
             f"pose latency {1e3 * (report['pose_latency_s'] or 0):.1f} ms",
             f"drive lag {1e3 * (report['drive_lag_s'] or 0):.1f} ms",
             f"belt scale {report['belt_scale'] or 0:.3f}",
             f"ticks per metre {report['ticks_per_metre'] or 0:.0f}", "",
             "unreliable: " + (", ".join(report["unreliable"]) or "none")]
    text_ax.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=10)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    except OSError as exc:
        raise CliError(f"cannot write {path!r}: {exc.strerror}", EXIT_ERROR) from None
    finally:
        plt.close(fig)
