"""The first reversal of the turn: the predicted x_o' and T' with and without the mirrored plan model
(`mirror_unseen_direction`), ekf-icr's and the truth, on the demo (docs/benchmark.md, issue 22).

The demo turns right, then left. At its first left turn the fusion has no level of that direction and
leans on the plan model; unmirrored, its knots there were still the seed (the gauge robot, x_o' 0).

    .venv/bin/python tools/plot_reversal.py [--seed 4] [--out docs/reversal.png]
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from harness.benchrun import RunSpec, run_lockstep
from harness.figures import figure_args, save

RUNS = (("predicted, mirrored (the default)", "predicted", ()),
        ("predicted, the seed (mirror_unseen_direction false)", "predicted",
         (("mirror_unseen_direction", False),)),
        ("ekf-icr", "ekf-icr", ()))
WINDOW_S = 2.0
"""Seconds shown either side of the reversal."""


def main() -> int:
    args = figure_args(__doc__, 4, "docs/reversal.png")
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for i, (label, controller, changes) in enumerate(RUNS):
        result = run_lockstep(RunSpec("demo", controller, args.seed, predictor=changes)).result
        tracked = result.tracked
        t = result.t[tracked]
        predicted = np.array([r.predicted for r, k in zip(result.records, tracked, strict=True) if k])
        omega = result.truth["omega"][tracked]
        if i == 0:
            turning = np.abs(omega) >= 0.05
            signs = np.sign(omega[turning])
            reversal = t[turning][np.flatnonzero(signs[1:] != signs[:-1])[0] + 1]
            for ax, key in zip(axes, ("x_o", "tread"), strict=False):
                ax.plot(t, 100.0 * result.truth[key][tracked], "k", lw=1.2, label="truth")
            axes[2].plot(t, omega, "k", lw=1.0)
        for ax, column in zip(axes, (0, 2), strict=False):
            ax.plot(t, 100.0 * predicted[:, column], lw=1.0,
                    label=f"{label}: RMS position error {100.0 * result.metrics.rms_m:.3f} cm")
    for ax, name in zip(axes, ("x_o' [cm]", "T' [cm]", "true omega [rad/s]"), strict=True):
        ax.set_ylabel(name)
        ax.axvline(reversal, color="grey", lw=0.5)
    axes[0].set_xlim(reversal - WINDOW_S, reversal + WINDOW_S)
    axes[0].legend(loc="lower left", fontsize=8)
    axes[0].set_title(f"demo, seed {args.seed}: the first left turn after the right ones")
    axes[2].set_xlabel("time [s]")
    return save(fig, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
