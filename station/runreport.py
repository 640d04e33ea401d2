"""`vtrack review RUN.rrd --png OUT.png`: one picture of a run, for a bug tracker or a CI artifact.

The paths on the ground map (desired, estimate, truth when recorded, virtual centre O'), the position
and heading errors over time with the states shaded, the virtual robot over time, and the summary's
figures in a text box. Drawn with matplotlib (the optional `plot` extra) from what
station.recording read back; 1760 x 1100 px.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from recording.view import GROUND_COLOURS, PATHS, TREAD_RANGE_CM, VIRTUAL_CENTRE_RANGE_CM
from station.recording import Recording, RunSummary, Series, format_summary

SIZE_IN, DPI = (16.0, 10.0), 110
STATE_COLOURS = {"IDLE": "#d9d9d9", "TRACKING": "#cfe8cf", "FINISHED": "#cfdcf0", "STOPPED": "#f3e3c3",
                 "FAULT": "#f4c7c3"}
_COLOUR = {name: tuple(c / 255.0 for c in colour) for _, name, colour, _ in PATHS}
_COLOUR["desired"] = (0.1, 0.1, 0.1)  # (the viewer's desired is white on black)


def _values(series: Series | None) -> tuple[np.ndarray, np.ndarray]:
    if series is None:
        return np.empty(0), np.empty(0)
    return series.t, np.array([v if isinstance(v, int | float) else math.nan for v in series.values], float)


def _xy_theta(s: dict[str, Series], entity: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t, x = _values(s.get(f"{entity}/x"))
    _, y = _values(s.get(f"{entity}/y"))
    _, theta = _values(s.get(f"{entity}/theta"))
    n = min(len(x), len(y), len(theta)) if len(theta) else min(len(x), len(y))
    return t[:n], x[:n], y[:n], theta[:n] if len(theta) else np.full(n, math.nan)


def _lighter(colour: tuple[int, int, int], amount: float = 0.55) -> tuple[float, float, float]:
    r, g, b = (c / 255.0 for c in colour)
    return (r + (1 - r) * amount, g + (1 - g) * amount, b + (1 - b) * amount)


def _draw_map(ax: Any, recording: Recording) -> None:
    from matplotlib.patches import Patch, Polygon

    s = recording.series
    grounds: list[Patch] = []
    layers = sorted((e for e in recording.static if e.startswith("/world/ground/") and e.count("/") == 3),
                    key=lambda e: int(e.rsplit("/", 1)[1]) if e.rsplit("/", 1)[1].isdigit() else 0)
    for entity in layers:
        vertices = recording.static[entity].get("Mesh3D:vertex_positions")
        label = recording.static.get(f"{entity}/name", {}).get("Points3D:labels") or ["ground"]
        if not vertices:
            continue
        name = str(label[0])
        colour = _lighter(GROUND_COLOURS.get(name, (150, 150, 170)))
        ax.add_patch(Polygon(np.asarray(vertices)[:, :2], closed=True, facecolor=colour, edgecolor="none",
                             zorder=0))
        if name not in [g.get_label() for g in grounds]:
            grounds.append(Patch(facecolor=colour, label=f"ground: {name}"))
    desired = s.get("/world/path/desired")
    if desired is not None:
        for k, strips in enumerate(desired.values):
            for strip in strips or []:
                xy = np.asarray(strip, dtype=float)[:, :2]
                ax.plot(xy[:, 0], xy[:, 1], color=_COLOUR["desired"], lw=2.4, ls="--", zorder=2,
                        label="desired" if k == 0 else None)
    t, x, y, theta = _xy_theta(s, "/pose")
    ax.plot(x, y, color=_COLOUR["estimate"], lw=1.3, zorder=3, label="estimate")
    _, tx, ty, _ = _xy_theta(s, "/truth")
    if tx.size:
        ax.plot(tx, ty, color=_COLOUR["truth"], lw=1.3, zorder=4, label="truth (simulator)")
    tp, px = _values(s.get("/virtual/predicted/x"))
    _, py = _values(s.get("/virtual/predicted/y"))
    if px.size and np.array_equal(tp, t) and py.size == px.size:  # O' in the world: centre + R(theta) (x, y)
        c, sn = np.cos(theta), np.sin(theta)
        ax.plot(x + c * px - sn * py, y + sn * px + c * py, color=_COLOUR["O'"], lw=0.6, alpha=0.7, zorder=1,
                label="virtual centre O'")
    if x.size:
        ax.plot(x[:1], y[:1], "o", color="black", ms=5, zorder=5, label="start")
    ax.set_aspect("equal", adjustable="datalim" if not layers else "box")
    ax.set_xlabel("x [m] (world, REP-103)")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.35)
    ax.set_title("paths on the ground map" if tx.size else "paths (no ground truth in this recording)")
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + grounds, loc="best", fontsize="small", framealpha=0.9)
    if layers:  # frame the paths, not the whole ground region
        xs = np.concatenate([v for v in (x, tx) if v.size]) if x.size or tx.size else np.zeros(1)
        ys = np.concatenate([v for v in (y, ty) if v.size]) if y.size or ty.size else np.zeros(1)
        pad = 0.15 * max(np.nanmax(xs) - np.nanmin(xs), np.nanmax(ys) - np.nanmin(ys), 0.5)
        ax.set_xlim(np.nanmin(xs) - pad, np.nanmax(xs) + pad)
        ax.set_ylim(np.nanmin(ys) - pad, np.nanmax(ys) + pad)


def _shade_states(ax: Any, summary: RunSummary) -> None:
    for name, start, end in summary.states:
        ax.axvspan(start, end, color=STATE_COLOURS.get(name, "#eeeeee"), zorder=0, lw=0)


def _true_error(s: dict[str, Series]) -> tuple[np.ndarray, np.ndarray] | None:
    truth, desired = _xy_theta(s, "/truth"), _xy_theta(s, "/desired")
    if not truth[0].size or not desired[0].size:
        return None
    _, it, idd = np.intersect1d(np.round(truth[0] * 1e6), np.round(desired[0] * 1e6), return_indices=True)
    return truth[0][it], np.hypot(truth[1][it] - desired[1][idd], truth[2][it] - desired[2][idd])


def write_report(out: Path, path: Path, recording: Recording, summary: RunSummary) -> None:
    """Draw the run report of `recording` (read from `path`) into the PNG `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    s = recording.series
    fig = plt.figure(figsize=SIZE_IN, dpi=DPI)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25], height_ratios=[1, 1, 1], hspace=0.32, wspace=0.18,
                            left=0.05, right=0.98, top=0.93, bottom=0.06)
    title = f"vtrack run {path.name}"
    if summary.ends_early:
        title += "  (FILE ENDS EARLY: what was written before the service stopped)"
    fig.suptitle(title, fontsize=14, fontweight="bold")
    _draw_map(fig.add_subplot(grid[0:2, 0]), recording)

    err = fig.add_subplot(grid[0, 1])
    _shade_states(err, summary)
    te, position = _values(s.get("/error/position"))
    err.plot(te, 100.0 * position, color="black", lw=1.0, label="|position| (estimate vs desired)")
    for axis, colour in (("x", "tab:blue"), ("y", "tab:orange")):
        tx, ex = _values(s.get(f"/error/{axis}"))
        err.plot(tx, 100.0 * ex, color=colour, lw=0.8, label=f"{axis} (body frame)")
    true = _true_error(s)
    if true is not None:
        err.plot(true[0], 100.0 * true[1], color="tab:red", lw=1.2, label="|position| truth vs desired")
    low, high = err.get_ylim()
    err.set_ylim(low, high + 0.45 * (high - low))  # room for the legend above the data
    err.set_ylabel("position error [cm]")
    err.grid(True, alpha=0.35)
    states = [Patch(color=STATE_COLOURS.get(n, "#eeeeee"), label=n) for n in dict.fromkeys(n for n, *_ in
                                                                                            summary.states)]
    handles, _ = err.get_legend_handles_labels()
    err.legend(handles=handles + states, loc="upper left", fontsize="small", ncol=3, framealpha=0.9)
    err.set_title("tracking error (states shaded)")

    heading = fig.add_subplot(grid[1, 1], sharex=err)
    _shade_states(heading, summary)
    th, eh = _values(s.get("/error/theta"))
    heading.plot(th, np.degrees(eh), color="tab:purple", lw=1.0, label="heading error")
    low, high = heading.get_ylim()
    heading.set_ylim(low, high + 0.2 * (high - low))
    heading.set_ylabel("heading error [deg]")
    heading.grid(True, alpha=0.35)
    heading.legend(loc="upper left", fontsize="small")

    virtual = fig.add_subplot(grid[2, 1], sharex=err)
    for name, colour, label in (("x", "tab:blue", "x_o'"), ("y", "tab:orange", "y_o'"),
                                ("tread", "tab:green", "T'")):
        tm, measured = _values(s.get(f"/virtual/measured/{name}"))
        virtual.plot(tm, 100.0 * measured, ".", color=colour, ms=1.5, alpha=0.35)
        tp, predicted = _values(s.get(f"/virtual/predicted/{name}"))
        virtual.plot(tp, 100.0 * predicted, color=colour, lw=1.2, label=f"{label} predicted")
    virtual.set_ylim(VIRTUAL_CENTRE_RANGE_CM[0], TREAD_RANGE_CM[1])
    virtual.set_ylabel("virtual robot [cm]")
    virtual.set_xlabel("vehicle time [s]")
    virtual.grid(True, alpha=0.35)
    virtual.legend(loc="upper left", fontsize="small", ncol=3,
                   title="lines: predicted (used by the controller); dots: measured, paper Eq. 6")
    virtual.set_title("virtual robot (body frame)")

    text = fig.add_subplot(grid[2, 0])
    text.axis("off")
    lines = format_summary(path.name, summary)
    text.text(0.0, 1.0, "\n".join(_wrap(line) for line in lines), family="monospace", fontsize=7.6,
              va="top", ha="left", transform=text.transAxes,
              bbox={"boxstyle": "round", "facecolor": "#f7f7f7", "edgecolor": "#999999"})
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


def _wrap(line: str, width: int = 92) -> str:
    """Long summary lines continue under the value column."""
    if len(line) <= width:
        return line
    cut = line.rfind(" ", 0, width)
    cut = width if cut <= 13 else cut
    return line[:cut] + "\n" + _wrap(" " * 13 + line[cut + 1:], width)
