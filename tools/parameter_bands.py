"""A source's parameter errors against raw paper Eq. 6's by how fast the vehicle turns (docs/benchmark.md).

The suite's parameter errors (`tools/suite_parameters.py`) count every sample turning at |true w| >= 0.1
rad/s. Near that bound the true virtual robot is Eq. 6 of a nearly straight motion: its centre and tread
swing by metres (the squares' straight legs). This splits the same error by |true w| band, and weighs
it by w^2 (what an error in x_o', y_o' or T' does to the motion, the velocity w p), so a corner's
errors show apart from the legs'. Each cell: the median over the conditions of each condition's mean
RMS error over seeds, against raw Eq. 6's on the same runs (held while unobservable, clipped to the
sources' bounds, as the suite's).

    .venv/bin/python tools/parameter_bands.py --scenario square --seeds 3
    .venv/bin/python tools/parameter_bands.py --scenario square --predictor plan_model=false
"""

from __future__ import annotations

import argparse
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.bench import default_workers
from harness.errors import CliError
from harness.suite import predictor_changes, select_conditions

BANDS = (0.1, 0.3, 0.5, 1.0)
"""Lower bounds of |true w| (rad/s) of the bands; the first is the suite's (PARAMETER_OMEGA_MIN)."""
COLUMNS = (*(f"|w| >= {b}" for b in BANDS), "w^2-weighted")


@dataclass(frozen=True)
class Job:
    suite: str
    condition: str
    seed: int
    controller: str
    changes: tuple[tuple[str, Any], ...]


def _errors(job: Job) -> tuple[str, list[tuple[dict[str, Any], dict[str, Any]]]]:
    """(condition, per column the source's and raw Eq. 6's `parameter_errors`)."""
    from harness.benchrun import RunSpec, parameter_samples, run_lockstep
    from vtrack.metrics import parameter_errors

    condition = select_conditions([job.condition], None, job.suite)[0]
    result = run_lockstep(RunSpec(condition.scenario, job.controller, job.seed, condition=condition,
                                  predictor=job.changes)).result
    samples = parameter_samples(condition, result)
    if samples is None:
        raise CliError(f"{job.condition} seed {job.seed} never tracked: no parameter errors")
    truth, omega, source, raw, bounds = samples
    columns = [{"omega_min": b} for b in BANDS] + [{"omega_weighted": True}]
    return job.condition, [tuple(parameter_errors(truth, omega, robots, **bounds, **column)
                                 for robots in (source, raw)) for column in columns]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="robust", help="the suite (default: robust)")
    parser.add_argument("--scenario", default="square", help="its conditions of this scenario, or 'all'")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per condition (default 3)")
    parser.add_argument("--controller", default="predicted", help="the source (default: predicted)")
    parser.add_argument("--predictor", nargs="*", metavar="FIELD=VALUE", help="PredictorConfig changes")
    parser.add_argument("--workers", type=int, default=default_workers())
    args = parser.parse_args()
    try:
        changes = predictor_changes(args.predictor)
        names = [c.name for c in select_conditions(None, None, args.suite)
                 if args.scenario in ("all", c.scenario)]
    except CliError as error:
        print(f"parameter_bands: {error}", file=sys.stderr)
        return 2
    if not names or args.seeds < 1:
        print(f"parameter_bands: no {args.scenario!r} conditions in suite {args.suite!r}, or no seeds",
              file=sys.stderr)
        return 2
    jobs = [Job(args.suite, n, s, args.controller, changes) for n in names for s in range(args.seeds)]
    by_condition: dict[str, list[list[tuple[dict[str, Any], dict[str, Any]]]]] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for done, (name, errors) in enumerate(pool.map(_errors, jobs), start=1):
            by_condition.setdefault(name, []).append(errors)
            print(f"\r{done}/{len(jobs)} runs", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    print(f"{args.controller} {' '.join(args.predictor or [])}: {len(names)} {args.scenario} conditions x "
          f"{args.seeds} seeds; x_o' and T' RMS [cm], the source's / raw Eq. 6's = ratio")
    print("| band | x_o' | T' |\n|---|---|---|")
    for c, column in enumerate(COLUMNS):
        cells = []
        for key in ("x_rms_m", "tread_rms_m"):
            ours, raw = (statistics.median(float(np.mean([runs[c][which][key] for runs in seeds]))
                                           for seeds in by_condition.values()) for which in (0, 1))
            cells.append(f"{100 * ours:.2f} / {100 * raw:.2f} = {ours / raw:.2f}")
        print(f"| {column} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
