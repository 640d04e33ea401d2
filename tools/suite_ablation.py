"""Ablation of the predicted strategy's changes on the robustness suite (docs/benchmark.md).

The reference controllers (naive, ekf-icr, oracle) do not depend on the predictor, so they run once
(or come from a suite's JSON, --reference); each variant runs "predicted" alone on the same conditions
and seeds. Prints one row per variant: the
median and worst ratio to oracle and to ekf-icr, the worst ratio to naive, the parameter errors, and
the median ratio to oracle per seed (its spread over seeds).

    .venv/bin/python tools/suite_ablation.py --max-conditions 12 --seeds 3
    .venv/bin/python tools/suite_ablation.py --max-conditions 16 --seeds 3 --reference suite.json
    .venv/bin/python tools/suite_ablation.py --seeds 3 --reference suite.json --only 6 --tables
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

from harness.bench import default_workers
from harness.benchreport import targets_markdown
from harness.suite import (
    failed,
    predictor_changes,
    run_conditions,
    select_conditions,
    suite_markdown,
    suite_targets,
    summarise_suite,
)

REFERENCES = ["naive", "ekf-icr", "oracle"]
FIXED_NOISE_NO_MEMORY = (("noise_scale_max", 1.0), ("restart_std", math.inf), ("level_per_direction", False))
"""The level filter of 15 Dec: its configured noise, restarted at the first sample after each pause."""
Changes = tuple[tuple[str, object], ...]
"""PredictorConfig (field, value) changes; a later change of a field replaces an earlier one."""
CONSTANT_LEVEL: Changes = (("level_slope_std", 0.0),)
"""The level filters' constant level, the default until the late afternoon of 22 Dec (rows 0-41)."""
PAPER: Changes = (("plan_model", False), *CONSTANT_LEVEL)
"""The paper's predictor alone, without issue 22's plan model: what rows 0-17 measure (its default in 6)."""
PLAN: Changes = (("plan_model", True), ("plan_regressor", "path"), ("plan_combine", "residual"),
                 ("plan_tread", False), ("plan_delay_s", 0.05), ("plan_feedforward", False), *CONSTANT_LEVEL)
"""Issue 22's first plan model: on the path's curvature, the sphere-AR models on its residual, the centre
(with the delay and the kappa_b ahead that rows 18-30 were measured with)."""
BELTS: Changes = (*PLAN, ("plan_regressor", "belts"))
"""The plan model on the belts' curvature (the radius table's coordinate) instead of the path's."""
NO_MIRROR: Changes = (("mirror_unseen_direction", False),)
"""A first turn in a direction starts from the initial robot, as every row before 47 was measured."""
BEFORE_PLAN: list[tuple[str, Changes]] = [
    (
        "paper structure as before (raw samples into the AR models, horizon 3)",
        (("level_noise", 0.0), ("gate_sigma", 0.0), ("horizon_steps", 3)),
    ),
    (
        "+ information-weighted level filter",
        (*FIXED_NOISE_NO_MEMORY, ("gate_sigma", 0.0), ("horizon_steps", 3)),
    ),
    ("+ innovation gate", (*FIXED_NOISE_NO_MEMORY, ("horizon_steps", 3))),
    (
        "+ horizon 1 step: the next cycle, when this command is applied (default of 15 Dec)",
        FIXED_NOISE_NO_MEMORY,
    ),
    ("+ learnt noise", (("restart_std", math.inf), ("level_per_direction", False))),
    ("+ the level kept through pauses (restart_std 0.03 rad)", (("level_per_direction", False),)),
    ("+ one level per turning direction (the paper's predictor's default)", ()),
    ("default without the gate", (("gate_sigma", 0.0),)),
    ("default, horizon 5: one period + the drives' ~40 ms response", (("horizon_steps", 5),)),
    ("default + calibrated prior (the [fixed] robot of the crawler's config)", (("calibrated_prior", True),)),
    ("default + fading when the level lags (fade_window 30)", (("fade_window", 30.0),)),
    ("default + a level linear in |w| (level_slope_std 0.02)", (("level_slope_std", 0.02),)),
    ("default, level_drift 0.002 instead of 0.001", (("level_drift", 0.002),)),
    ("default, level_drift 0.0007 (a slower level)", (("level_drift", 0.0007),)),
    ("default, noise_window 300 instead of 100", (("noise_window", 300.0),)),
    ("default, gate_sigma 3 instead of 4", (("gate_sigma", 3.0),)),
    ("default + a level linear in |w| (level_slope_std 0.01)", (("level_slope_std", 0.01),)),
    ("default, forgetting 0.995 instead of 0.99", (("forgetting", 0.995),)),
]
BEFORE_MIRROR: list[tuple[str, Changes]] = [
    *((label, (*PAPER, *changes)) for label, changes in BEFORE_PLAN),
    ("+ the plan model alone (its robot at the plan's curvature, no sphere-AR)",
     (*PLAN, ("plan_combine", "alone"))),
    ("+ the plan model, the sphere-AR models on its residual, T' included (plan_tread true)",
     (*PLAN, ("plan_tread", True))),
    ("plan model, samples weighed by level_noise / |w| instead of Eq. 6's covariance",
     (*PLAN, ("eq6_covariance", False))),
    ("plan model, plan_lead_s 0.05 (the parameters for 5 cycles ahead)", (*PLAN, ("plan_lead_s", 0.05))),
    ("plan model, plan_delay_s 0 (learn at the plan's curvature of this cycle)",
     (*PLAN, ("plan_delay_s", 0.0))),
    ("plan model, plan_forgetting 0.995", (*PLAN, ("plan_forgetting", 0.995))),
    ("plan model, plan_forgetting 0.9995", (*PLAN, ("plan_forgetting", 0.9995))),
    ("+ the plan model for the centre only, T' from its AR model (plan_model true)", PLAN),
    ("plan model on the belts' curvature, centre only (plan_regressor belts)", BELTS),
    ("plan model on the belts' curvature, T' included", (*BELTS, ("plan_tread", True))),
    ("plan model on the belts' curvature, T' included, plan_lead_s 0.05",
     (*BELTS, ("plan_tread", True), ("plan_lead_s", 0.05))),
    ("plan model on the belts' curvature alone (no sphere-AR)", (*BELTS, ("plan_combine", "alone"))),
    ("plan model on the belts' curvature alone, plan_forgetting 0.9995",
     (*BELTS, ("plan_combine", "alone"), ("plan_forgetting", 0.9995))),
    ("+ the plan model on the belts' curvature fused with the paper's prediction, T' included, at the "
     "feed-forward's kappa_b (the default of the afternoon of 22 Dec)", CONSTANT_LEVEL),
    ("the afternoon's default, the centre only (plan_tread false)", (*CONSTANT_LEVEL, ("plan_tread", False))),
    ("the afternoon's default on the path's curvature (plan_regressor path)",
     (*CONSTANT_LEVEL, ("plan_regressor", "path"))),
    *((f"the afternoon's default, plan_prior_std {std}", (*CONSTANT_LEVEL, ("plan_prior_std", std)))
      for std in (0.01, 0.02, 0.03)),
    ("the afternoon's default, the kappa_b ahead as kappa T' / B (plan_feedforward false)",
     (*CONSTANT_LEVEL, ("plan_feedforward", False))),
    *((f"the afternoon's default, plan_delay_s {delay}", (*CONSTANT_LEVEL, ("plan_delay_s", delay)))
      for delay in (0.0, 0.02, 0.05)),
    ("the default at aa7c56e (kappa T' / B, plan_delay_s 0.05)",
     (*CONSTANT_LEVEL, ("plan_feedforward", False), ("plan_delay_s", 0.05))),
    ("+ a level linear in |w| (level_slope_std 0.05, the late afternoon's default)", ()),
    *((f"the late afternoon's default, level_slope_std {std}", (("level_slope_std", std),))
      for std in (0.03, 0.1)),
    ("the afternoon's default, level_drift 0.003 instead of 0.001",
     (*CONSTANT_LEVEL, ("level_drift", 0.003))),
    ("the late afternoon's default, level_drift 0.003 instead of 0.001", (("level_drift", 0.003),)),
]
VARIANTS: list[tuple[str, Changes]] = [
    *((label, (*changes, *NO_MIRROR)) for label, changes in BEFORE_MIRROR),
    ("+ the plan model's knots of a turning direction not driven yet are the other's, mirrored "
     "(mirror_unseen_direction, the default)", ()),
]


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--suite", default="robust", help="robust (default) or hard")
    parser.add_argument("--conditions", nargs="+")
    parser.add_argument("--max-conditions", type=int)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=default_workers())
    parser.add_argument("--only", type=int, nargs="+", help="variant indices to run (default all)")
    parser.add_argument("--predictor", nargs="+", metavar="FIELD=VALUE",
                        help="run one variant of these PredictorConfig changes instead of the list's")
    parser.add_argument("--json", type=Path, help="write every variant's summary")
    parser.add_argument("--reference", type=Path, help="take the reference runs from this suite JSON")
    parser.add_argument("--tables", action="store_true",
                        help="also print each variant's suite tables and targets (with the references)")
    args = parser.parse_args()
    conditions = select_conditions(args.conditions, args.max_conditions, args.suite)
    started = time.perf_counter()
    if args.reference is not None:
        names = {c.name for c in conditions}
        runs = json.loads(args.reference.read_text(encoding="utf-8"))["runs"]
        reference = [r for r in runs if r["controller"] in REFERENCES and r["condition"]["name"] in names
                     and r["seed"] < args.seeds]
    else:
        reference, _ = run_conditions(conditions, REFERENCES, args.seeds, args.workers, None)
    rows, out = [], {}
    variants = VARIANTS if args.predictor is None else [(" ".join(args.predictor),
                                                         predictor_changes(args.predictor))]
    for i, (label, changes) in enumerate(variants):
        if args.only and args.predictor is None and i not in args.only:
            continue
        records, _ = run_conditions(conditions, ["predicted"], args.seeds, args.workers, None, changes)
        table = summarise_suite([*reference, *records], ["predicted", *REFERENCES])
        out[label] = {"changes": dict(changes), "summary": table, "predicted_rms_m": _per_condition(records),
                      "runs": records}
        p = table["controllers"]["predicted"]
        seeds = p["to_oracle"]["median_per_seed"]
        spread = statistics.stdev(seeds) if len(seeds) > 1 else 0.0
        params = p["parameters"]
        rows.append(
            f"| {label} | {p['to_oracle']['median']:.3f} ± {spread:.3f} | {p['to_oracle']['worst']:.2f} | "
            f"{p['to_ekf-icr']['median']:.3f} | {p['to_ekf-icr']['worst']:.2f} | "
            f"{p['to_naive']['worst']:.2f} | "
            f"{100 * params['x_rms_m']['median']:.2f} | {100 * params['y_rms_m']['median']:.2f} | "
            f"{100 * params['tread_rms_m']['median']:.2f} | {p['failed']} |"
        )
        print(rows[-1], flush=True)
        if args.tables:
            checks = targets_markdown(suite_targets(table, args.suite))
            print(f"\n### {label}\n\n{suite_markdown(table)}\n\n{checks}\n", flush=True)
    eq6 = table["eq6"]
    print(
        f"\n{len(conditions)} conditions x {args.seeds} seeds, {time.perf_counter() - started:.0f} s; "
        f"raw Eq. 6 errors (last variant's runs): x_o' {100 * eq6['x_rms_m']['median']:.2f}, y_o' "
        f"{100 * eq6['y_rms_m']['median']:.2f}, T' {100 * eq6['tread_rms_m']['median']:.2f} cm\n"
    )
    print(
        "| variant | / oracle median ± over seeds | / oracle worst | / ekf-icr median | / ekf-icr worst | "
        "/ naive worst | x_o' err [cm] | y_o' err [cm] | T' err [cm] | failed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=str) + "\n", encoding="utf-8")
    return 0


def _per_condition(records: list[dict]) -> dict[str, list[float | None]]:
    """Each condition's RMS per seed (None: a failed run), for per-condition comparisons."""
    out: dict[str, list[float | None]] = {}
    for r in records:
        out.setdefault(r["condition"]["name"], []).append(None if failed(r) else r["rms_m"])
    return out


if __name__ == "__main__":
    sys.exit(main())
