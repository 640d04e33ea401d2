"""Where the plan model is read: the belts' curvature the controller commands against the kappa_b ahead,
and the predicted T' error, on the default bench's figure-eight (docs/benchmark.md, issue 22).

Runs the figure-eight in lockstep twice, with the default predictor and with `plan_feedforward` off
(kappa_b ahead = kappa T' / B), and plots for each: the commanded belts' kappa_b, the kappa_b ahead the
plan model was read at (recomputed from the plan and the predicted robot of each cycle), and the
predicted T' less the true one (0.5 s running mean: the slow bias the tracking error follows).

    .venv/bin/python tools/plot_plan_curvature.py [--seed 0] [--out docs/plan_curvature.png]
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from harness.benchrun import RunSpec, run_lockstep
from harness.figures import figure_args, save
from vtrack.plan_model import belt_curvature, commanded_belt_curvature, plan_point
from vtrack.prediction import PredictorConfig
from vtrack.vehicle import DEFAULT_VEHICLE

VARIANTS = (("the default (feed-forward kappa_b)", ()), ("kappa T' / B (plan_feedforward false)",
                                                        (("plan_feedforward", False),)))
MEAN_WINDOW = 50
"""Cycles of the running mean of the T' error (0.5 s at 100 Hz)."""


def main() -> int:
    args = figure_args(__doc__, 0, "docs/plan_curvature.png")
    gauge, delay = DEFAULT_VEHICLE.gauge, PredictorConfig().plan_delay_s
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    for i, (label, changes) in enumerate(VARIANTS):
        run = run_lockstep(RunSpec("figure-eight", "predicted", args.seed, predictor=changes))
        result, feedforward = run.result, not changes
        tracked = result.tracked
        records = [r for r, k in zip(result.records, tracked, strict=True) if k]
        t = result.t[tracked] - run.start
        commanded = np.array([belt_curvature(r.cmd_right, r.cmd_left, gauge) for r in records])
        ahead = []
        for r, tr in zip(records, t, strict=True):
            x_o, y_o, tread = r.predicted
            plan = plan_point(run.trajectory, tr, 0.0, delay, (x_o, y_o) if feedforward else None)
            ahead.append(commanded_belt_curvature(plan, tread, gauge))
        if i == 0:
            top.plot(t, commanded, "k", lw=0.8, label="the belts commanded")
        top.plot(t, ahead, lw=1.0, label=f"kappa_b ahead: {label}")
        error = np.array([r.predicted[2] for r in records]) - result.truth["tread"][tracked]
        turning = np.abs(result.truth["omega"][tracked]) >= 0.1
        error = np.convolve(np.where(turning, error, 0.0), np.ones(MEAN_WINDOW) / MEAN_WINDOW, "same")
        bottom.plot(t, 100.0 * error, lw=1.0,
                    label=f"{label}: RMS position error {100.0 * result.metrics.rms_m:.3f} cm")
    top.set_ylabel("belt curvature kappa_b [1/m]")
    top.set_ylim(-5.0, 5.0)
    top.legend(loc="upper left", fontsize=8)
    top.set_title(f"figure-eight, seed {args.seed}: where the plan model is read")
    bottom.axhline(0.0, color="k", lw=0.5)
    bottom.set_ylabel("predicted - true T', 0.5 s mean [cm]")
    bottom.set_xlabel("trajectory time [s]")
    bottom.legend(loc="upper left", fontsize=8)
    return save(fig, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
