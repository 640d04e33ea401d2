"""Plot a run from its MCAP export with tools that are not vtrack's: rosbags decodes, matplotlib draws.

    .venv/bin/python tools/plot_mcap.py RUN.mcap OUT.png

Left: the paths (/vtrack/path/desired, the last /vtrack/path/estimate and /vtrack/path/truth) in `odom`, and
the pose fixes (/vtrack/pose_fix) when the CAN log was merged. Right: the virtual tread T' the controller
used with its predicted std (/vtrack/virtual/predicted, .../predicted_std, by their layout labels) and the
belts (/vtrack/belts, commanded against measured), over the messages' log time. Only the file's own
message definitions are used (rosbags' AnyReader), nothing of vtrack is imported.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from rosbags.highlevel import AnyReader


def read(path: Path) -> dict[str, list[tuple[float, object]]]:
    """Every message by topic as (log time s, decoded message)."""
    out: dict[str, list[tuple[float, object]]] = {}
    with AnyReader([path]) as reader:
        for connection, t_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((t_ns / 1e9, message))
    return out


def column(messages: list[tuple[float, object]], label: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(times, values) of one named entry of Float64MultiArray messages, found by the layout's label."""
    if not messages:
        return np.empty(0), np.empty(0)
    dim = messages[0][1].layout.dim[0]  # type: ignore[attr-defined]
    assert dim.label == label, dim.label
    i = label.split(",").index(name)
    return np.array([t for t, _ in messages]), np.array([m.data[i] for _, m in messages])  # type: ignore[attr-defined]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mcap", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args()
    m = read(args.mcap)
    fig = plt.figure(figsize=(13, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1))
    ax = fig.add_subplot(grid[:, 0])
    styles = {"desired": ("0.35", 2.5, "--"), "estimate": ("tab:blue", 1.5, "-"),
              "truth": ("tab:orange", 1.5, "-")}
    for name, (colour, width, style) in styles.items():
        topic = f"/vtrack/path/{name}"
        if topic in m:
            poses = m[topic][-1][1].poses  # type: ignore[attr-defined]
            xy = np.array([(p.pose.position.x, p.pose.position.y) for p in poses])
            ax.plot(xy[:, 0], xy[:, 1], style, color=colour, lw=width, label=f"{topic} ({len(poses)} poses)")
    if "/vtrack/pose_fix" in m:
        fixes = np.array([(p.pose.position.x, p.pose.position.y)  # type: ignore[attr-defined]
                          for _, p in m["/vtrack/pose_fix"]])
        ax.plot(fixes[:, 0], fixes[:, 1], ".", color="tab:green", ms=3,
                label=f"/vtrack/pose_fix ({len(fixes)})")
    ax.set(aspect="equal", xlabel="x [m] (odom)", ylabel="y [m] (odom)", title=f"{args.mcap.name}: paths")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)

    ax = fig.add_subplot(grid[0, 1])
    label = "x_o,y_o,tread"
    t, tread = column(m.get("/vtrack/virtual/predicted", []), label, "tread")
    ts, std = column(m.get("/vtrack/virtual/predicted_std", []), label, "tread")
    ax.plot(t, 100 * tread, color="tab:purple", lw=1.2, label="T' predicted")
    if ts.size:
        at = np.interp(ts, t, tread)
        ax.fill_between(ts, 100 * (at - std), 100 * (at + std), color="tab:purple", alpha=0.2,
                        label="± predicted std")
    ax.set(ylim=(0, 80), ylabel="T' [cm]", title="/vtrack/virtual/predicted, .../predicted_std (tread)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)

    ax = fig.add_subplot(grid[1, 1], sharex=ax)
    belts = m.get("/vtrack/belts", [])
    if belts:
        t = np.array([b[0] for b in belts])
        data = np.array([b[1].data for b in belts])  # type: ignore[attr-defined]
        for i, (name, style) in enumerate((("cmd left", "--"), ("cmd right", "--"), ("speed left", "-"),
                                           ("speed right", "-"))):
            ax.plot(t, data[:, i], style, lw=1, color="tab:red" if "left" in name else "tab:blue", label=name)
    ax.set(xlabel="log time = vehicle time [s]", ylabel="belt [m/s]",
           title="/vtrack/belts (layout cmd,speed x left,right)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, ncol=2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
