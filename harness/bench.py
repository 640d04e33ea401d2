"""`vtrack bench`: the tracking benchmark, scenarios x controllers x seeds in lockstep; `--perf` for speed.

Every run joins the simulator and the real vehicle-service loop (harness/lockstep.py). The "fixed"
controller's constants come from a calibration run on concrete, done once per bench and printed.
Runs spread over spawned worker processes; each is deterministic under its seed, so the figures do
not depend on the number of workers. Exit status: 0 when the bench ran (failed runs are results, in
the table), 1 when --plot lacks matplotlib, 2 on bad usage (unknown names list the valid ones).
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
import time
from concurrent.futures import Future, wait
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from harness.errors import EXIT_REFUSED, CliError

if TYPE_CHECKING:
    from harness.benchrun import RunOutcome

DEFAULT_SEEDS = 5


def add_parser(subparsers: Any) -> None:
    """Register `vtrack bench` on the `vtrack` command's subparsers."""
    parser = subparsers.add_parser(
        "bench", help="tracking benchmark: scenarios x controllers x seeds, simulator in lockstep",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", metavar="NAME",
                        help="scenarios to run (space or comma separated; default: circle figure-eight "
                             "s-curve square slope)")
    parser.add_argument("--controllers", nargs="+", metavar="NAME",
                        help="controllers to compare (default: naive pure-pursuit fixed ekf-icr predicted "
                             "oracle)")
    parser.add_argument("--seeds", type=int, metavar="N",
                        help=f"seeds 0..N-1 per scenario and controller (default {DEFAULT_SEEDS}; 3 per "
                             f"condition with --suite)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write every run and the summary as JSON")
    parser.add_argument("--plot", type=Path, metavar="PATH.png",
                        help="figure of each scenario's desired and actual paths, seed 0 (needs matplotlib)")
    parser.add_argument("--workers", type=int, default=default_workers(), metavar="N",
                        help="worker processes (default: the cores available, %(default)s here)")
    parser.add_argument("--max-time", type=float, metavar="S",
                        help="cap each run at S simulated seconds after the upload (quick looks)")
    parser.add_argument("--suite", metavar="NAME",
                        help="instead of the scenarios: a robustness suite (robust: a designed sample of "
                             "grounds, crawlers, noise, lags, latencies, gyro bias; hard: conditions "
                             "where the parameters move fastest, for telling the parameter sources apart; "
                             "docs/benchmark.md)")
    parser.add_argument("--conditions", nargs="+", metavar="NAME",
                        help="with --suite: only these conditions (r01, r02, ... or h01, ...)")
    parser.add_argument("--max-conditions", type=int, metavar="N",
                        help="with --suite: only the first N conditions of the design (quick looks)")
    parser.add_argument("--predictor", nargs="+", metavar="FIELD=VALUE",
                        help="with --suite: change the predicted strategy's PredictorConfig (ablations), "
                             "e.g. horizon_steps=5 level_noise=0")
    parser.add_argument("--perf", action="store_true",
                        help="instead of tracking: control-cycle compute time, lockstep speed, CAN bus load")
    parser.set_defaults(func=run)


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _names(given: list[str] | None, valid: tuple[str, ...], what: str,
           default: tuple[str, ...] | None = None) -> list[str]:
    if not given:
        return list(valid if default is None else default)
    names = [n for item in given for n in item.split(",") if n]
    unknown = [n for n in names if n not in valid]
    if unknown:
        listed = ", ".join(map(repr, unknown))
        raise CliError(f"unknown {what} {listed}; valid {what}s: {', '.join(valid)}", EXIT_REFUSED)
    return list(dict.fromkeys(names))


def run(args: argparse.Namespace) -> int:
    """Run the bench (or the performance figures with --perf) and print the results."""
    if args.perf:
        from harness.benchperf import run_perf

        return run_perf()
    from sim.scenarios import BENCH_SCENARIOS, SCENARIO_NAMES
    from vtrack.strategies import STRATEGY_NAMES

    controllers = _names(args.controllers, STRATEGY_NAMES, "controller")
    if args.suite is not None:
        from harness.suite import run_suite

        return run_suite(args, controllers)
    scenarios = _names(args.scenarios, SCENARIO_NAMES, "scenario", BENCH_SCENARIOS)
    if args.seeds is None:
        args.seeds = DEFAULT_SEEDS
    if args.seeds < 1 or args.workers < 1:
        raise CliError(f"--seeds and --workers must be >= 1, got {args.seeds} and {args.workers}",
                       EXIT_REFUSED)
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise CliError(f"--max-time must be > 0 seconds, got {args.max_time}", EXIT_REFUSED)
    if args.plot is not None:
        from harness.benchreport import require_matplotlib

        require_matplotlib()  # before the runs, not after
    full_grid = (set(scenarios) >= set(BENCH_SCENARIOS) and set(controllers) == set(STRATEGY_NAMES)
                 and args.seeds >= DEFAULT_SEEDS and args.max_time is None)
    started = time.perf_counter()
    outcomes, fixed = _run_grid(scenarios, controllers, args.seeds, args.workers, args.max_time,
                                trace=args.plot is not None)
    wall = time.perf_counter() - started
    _report(outcomes, fixed, scenarios, controllers, args, wall, full_grid)
    return 0


def _run_grid(scenarios: list[str], controllers: list[str], seeds: int, workers: int,
              max_time: float | None, *, trace: bool) -> tuple[list[RunOutcome], dict[str, Any] | None]:
    """All runs (in grid order) and the calibration's figures (None without the fixed controller)."""
    from harness.benchrun import (
        CALIBRATION_SEED,
        Pool,
        RunOutcome,
        RunSpec,
        calibrate,
        failed_record,
        run_one,
    )

    specs = [RunSpec(s, c, seed, max_time=max_time, trace=trace and seed == 0)
             for s in scenarios for c in controllers for seed in range(seeds)]
    fixed: dict[str, Any] | None = None
    needs_fixed = "fixed" in controllers
    with Pool(workers) as pool, tqdm(total=len(specs) + needs_fixed, desc="bench", unit="run",
                                     file=sys.stderr, dynamic_ncols=True) as bar:
        def counted(future: Future[Any]) -> Future[Any]:
            future.add_done_callback(lambda _f: bar.update())
            return future

        calibration = counted(pool.submit(calibrate, CALIBRATION_SEED, max_time)) if needs_fixed else None
        futures = {spec: counted(pool.submit(run_one, spec)) for spec in specs if spec.controller != "fixed"}
        if calibration is not None:
            try:
                robot, cycles = calibration.result()
            except Exception as exc:
                error = f"calibration failed: {type(exc).__name__}: {exc}"
                fixed = {"error": error}
                tqdm.write(f"fixed controller: {error}", file=sys.stdout)
            else:
                fixed = {"x": robot.x, "y": robot.y, "tread": robot.tread, "cycles": cycles,
                         "run": f"naive, calibration figure-eight on concrete, seed {CALIBRATION_SEED}"}
                tqdm.write(f"fixed controller: x_o' = {robot.x:+.4f} m, y_o' = {robot.y:+.4f} m, "
                           f"T' = {robot.tread:.4f} m, identified from {cycles} cycles of {fixed['run']}",
                           file=sys.stdout)
            for spec in specs:
                if spec.controller == "fixed" and "error" not in fixed:
                    calibrated = replace(spec, fixed_robot=(robot.x, robot.y, robot.tread))
                    futures[calibrated] = counted(pool.submit(run_one, calibrated))
        wait(list(futures.values()))
    by_key = {(s.scenario, s.controller, s.seed): f.result() for s, f in futures.items()}
    outcomes = []
    for spec in specs:
        outcome = by_key.get((spec.scenario, spec.controller, spec.seed))
        if outcome is None:  # "fixed" without a calibration
            outcome = RunOutcome(failed_record(spec, (fixed or {}).get("error", "not run"), 0.0))
        outcomes.append(outcome)
    return outcomes, fixed


def _report(outcomes: list[RunOutcome], fixed: dict[str, Any] | None, scenarios: list[str],
            controllers: list[str], args: argparse.Namespace, wall: float, full_grid: bool) -> None:
    from harness.benchreport import markdown_table, target_checks, targets_markdown, write_json

    records = [o.record for o in outcomes]
    sim_time = sum(r["sim_time_s"] or 0.0 for r in records)
    checks = target_checks(records, wall, full_grid=full_grid)
    print(f"\n## Tracking benchmark: {len(scenarios)} scenarios x {len(controllers)} controllers x "
          f"{args.seeds} seeds\n")
    print("Mean ± standard deviation over seeds; errors of the true vehicle centre against the desired "
          "trajectory at the same time.\n")
    print(markdown_table(records))
    print("\n## Targets\n")
    print(targets_markdown(checks))
    print(f"\nbench wall time {wall:.1f} s on {args.workers} worker(s): {sim_time:.0f} s simulated "
          f"({sim_time / wall:.0f} x real time overall)")
    if args.json is not None:
        meta = {"command": "vtrack " + shlex.join(sys.argv[1:]),
                "scenarios": scenarios, "controllers": controllers, "seeds": args.seeds,
                "workers": args.workers, "max_time_s": args.max_time, "wall_s": wall,
                "sim_time_s": sim_time, "fixed_robot": fixed}
        write_json(args.json, records, meta, checks)
        print(f"JSON: {args.json}")
    if args.plot is not None:
        _plot(args.plot, outcomes, scenarios, args.seeds)


def _plot(path: Path, outcomes: list[RunOutcome], scenarios: list[str], seeds: int) -> None:
    from harness.benchreport import plot_paths
    from sim.scenarios import scenario

    desired = {}
    for name in scenarios:
        a = scenario(name).trajectory().arrays()
        desired[name] = (a["x"].tolist(), a["y"].tolist())
    traces = {(o.record["scenario"], o.record["controller"]): o.trace
              for o in outcomes if o.trace is not None}
    grounds = "; ".join(f"{name} {_ground_of(name)}" for name in scenarios)
    caption = (f"Paths and lateral errors: seed 0. Actual = ground truth (the simulator's true vehicle "
               f"centre), against the desired pose at the same time.\nGround: {grounds}.\n"
               f"RMS: mean ± sd over {seeds} seed{'s' if seeds > 1 else ''} (0..{seeds - 1}), log scale.")
    plot_paths(path, desired, traces, [o.record for o in outcomes], caption)
    print(f"figure: {path}")


def _ground_of(name: str) -> str:
    """The scenario's ground in words, for the figure's caption."""
    from sim.scenarios import scenario

    sc = scenario(name)
    ground_map = sc.ground_map()
    kinds = ([ground_map.default.name, *(r.ground.name for r in ground_map.regions)] if ground_map is not None
             else [sc.ground])
    words = " then ".join(dict.fromkeys(k.replace("_", " ") for k in kinds))
    if sc.slope_deg:
        words += f", {sc.slope_deg:g}° lateral slope"
    if sc.cog_offset:
        words += f", CoG {100 * sc.cog_offset:g} cm forward"
    return words
