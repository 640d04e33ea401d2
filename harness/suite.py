"""`vtrack bench --suite robust`: the robustness suite, a designed sample of conditions x controllers x seeds.

Every run is a lockstep run of the simulator and the real vehicle-service loop (as the default bench's),
under one condition of `harness.conditions.robust_design`. Per controller the suite reports the median
and the worst, over the conditions, of its RMS error relative to the oracle's and to ekf-icr's in the
same condition (each the mean over the seeds), and, for every parameter source, the RMS errors of x_o',
y_o' and T' against the simulator's true instantaneous virtual robot; "eq6" is raw paper Eq. 6 on the
loop's estimate, the measurement every source starts from. The "fixed" controller is calibrated once per
crawler, on concrete.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from tqdm import tqdm

from harness.benchreport import TargetCheck, targets_markdown, write_json
from harness.benchrun import CALIBRATION_SEED, Pool, RunOutcome, RunSpec, calibrate, failed_record, run_one
from harness.conditions import HARD_CONDITIONS, Condition, calibration_condition, robust_design
from harness.errors import EXIT_REFUSED, CliError

SUITES = ("robust", "hard")
DEFAULT_SEEDS = 3
PARAMETERS = (("x_rms_m", "x_o'"), ("y_rms_m", "y_o'"), ("tread_rms_m", "T'"))
Record = dict[str, Any]


def suite_conditions(suite: str) -> tuple[Condition, ...]:
    """The conditions of the suite called `suite` (one of SUITES)."""
    if suite not in SUITES:
        raise CliError(f"unknown suite {suite!r}; valid suites: {', '.join(SUITES)}", EXIT_REFUSED)
    return robust_design() if suite == "robust" else HARD_CONDITIONS


def select_conditions(names: Sequence[str] | None, max_conditions: int | None,
                      suite: str = "robust") -> list[Condition]:
    """The suite's conditions named (all when none), at most `max_conditions` of them (the first);
    unknown names list the valid ones."""
    design = suite_conditions(suite)
    by_name = {c.name: c for c in design}
    if names:
        wanted = [n for item in names for n in item.split(",") if n]
        unknown = [n for n in wanted if n not in by_name]
        if unknown:
            raise CliError(
                f"unknown condition {', '.join(map(repr, unknown))}; valid conditions of the "
                f"{suite} suite: {', '.join(by_name)}",
                EXIT_REFUSED,
            )
        chosen = [by_name[n] for n in dict.fromkeys(wanted)]
    else:
        chosen = list(design)
    if max_conditions is not None:
        if max_conditions < 1:
            raise CliError(f"--max-conditions must be >= 1, got {max_conditions}", EXIT_REFUSED)
        chosen = chosen[:max_conditions]
    return chosen


def run_suite(args: argparse.Namespace, controllers: list[str]) -> int:
    """Run the suite named args.suite and print its tables (and write --json)."""
    conditions = select_conditions(args.conditions, args.max_conditions, args.suite)
    seeds = args.seeds if args.seeds is not None else DEFAULT_SEEDS
    if seeds < 1 or args.workers < 1:
        raise CliError(f"--seeds and --workers must be >= 1, got {seeds} and {args.workers}", EXIT_REFUSED)
    predictor = predictor_changes(args.predictor)
    started = time.perf_counter()
    records, fixed = run_conditions(conditions, controllers, seeds, args.workers, args.max_time, predictor)
    wall = time.perf_counter() - started
    table = summarise_suite(records, controllers)
    sim_time = sum(r["sim_time_s"] or 0.0 for r in records)
    print(f"\n## {args.suite.capitalize()} suite: {len(conditions)} conditions x {len(controllers)} "
          f"controllers x {seeds} seeds")
    print("\nEach condition's RMS is the mean over its seeds; a ratio compares two controllers in the same "
          "condition (conditions where the reference failed are left out of its ratios).\n")
    print(suite_markdown(table))
    gaps = condition_markdown(records, controllers)
    if gaps:
        print("\nPer condition, RMS [cm] (mean over seeds) and the ratios that show how hard it is:\n")
        print(gaps)
    checks = suite_targets(table, args.suite)
    if checks:
        print("\n## Targets\n")
        print(targets_markdown(checks))
    print(
        f"\nsuite wall time {wall:.1f} s on {args.workers} worker(s): {len(records)} runs, {sim_time:.0f} s "
        f"simulated"
    )
    if args.json is not None:
        meta = {
            "command": "vtrack " + shlex.join(sys.argv[1:]),
            "suite": args.suite,
            "conditions": [c.fields() for c in conditions],
            "controllers": controllers,
            "seeds": seeds,
            "workers": args.workers,
            "max_time_s": args.max_time,
            "predictor": dict(predictor),
            "wall_s": wall,
            "sim_time_s": sim_time,
            "fixed_robot": fixed,
            "suite_summary": _json_ready(table),
        }
        write_json(args.json, records, meta, checks)
        print(f"JSON: {args.json}")
    return 0


def predictor_changes(items: Sequence[str] | None) -> tuple[tuple[str, Any], ...]:
    """--predictor FIELD=VALUE items as (field, value) pairs (values are JSON: numbers, true, false;
    a text field's value as it stands), checked by building the configuration."""
    from harness.benchrun import predictor_config
    from vtrack.errors import VtrackError
    from vtrack.prediction import PredictorConfig
    from vtrack.vehicle import DEFAULT_VEHICLE

    fields = {f.name: f for f in dataclasses.fields(PredictorConfig)}
    valid = list(fields)
    changes = []
    for item in items or ():
        name, sep, text = item.partition("=")
        if not sep or name not in valid:
            raise CliError(
                f"--predictor takes FIELD=VALUE with a field of PredictorConfig, got {item!r}; "
                f"valid fields: {', '.join(valid)}",
                EXIT_REFUSED,
            )
        try:
            value = text if fields[name].type in (str, "str") else json.loads(text)
        except json.JSONDecodeError:
            raise CliError(
                f"--predictor {name}: {text!r} is not a number, true or false", EXIT_REFUSED
            ) from None
        changes.append((name, tuple(value) if isinstance(value, list) else value))
    try:
        predictor_config(DEFAULT_VEHICLE, tuple(changes))
    except (VtrackError, TypeError) as exc:
        raise CliError(f"--predictor: {exc}", EXIT_REFUSED) from None
    return tuple(changes)


def run_conditions(
    conditions: Sequence[Condition],
    controllers: Sequence[str],
    seeds: int,
    workers: int,
    max_time: float | None,
    predictor: tuple[tuple[str, Any], ...] = (),
) -> tuple[list[Record], dict[str, Any]]:
    """Every run's record (condition, controller, seed order) and the fixed controller's calibrations."""
    specs = [
        RunSpec(
            c.scenario,
            k,
            seed,
            max_time=max_time,
            condition=c,
            predictor=predictor if k == "predicted" else (),
        )
        for c in conditions
        for k in controllers
        for seed in range(seeds)
    ]
    crawlers = sorted({c.crawler for c in conditions}) if "fixed" in controllers else []
    fixed: dict[str, Any] = {}
    with (
        Pool(workers) as pool,
        tqdm(
            total=len(specs) + len(crawlers), desc="suite", unit="run", file=sys.stderr, dynamic_ncols=True
        ) as bar,
    ):
        calibrations = {
            name: pool.submit(calibrate, CALIBRATION_SEED, max_time, calibration_condition(name))
            for name in crawlers
        }
        for name, future in calibrations.items():
            try:
                robot, cycles = future.result()
                fixed[name] = {"x": robot.x, "y": robot.y, "tread": robot.tread, "cycles": cycles}
            except Exception as exc:
                fixed[name] = {"error": f"calibration failed: {type(exc).__name__}: {exc}"}
            bar.update()
        futures = []
        for spec in specs:
            if spec.controller == "fixed":
                cal = (
                    fixed[spec.condition.crawler] if spec.condition is not None else {"error": "no condition"}
                )
                if "error" in cal:
                    futures.append(cal["error"])
                    bar.update()
                    continue
                spec = replace(spec, fixed_robot=(cal["x"], cal["y"], cal["tread"]))
            future = pool.submit(run_one, spec)
            future.add_done_callback(lambda _f: bar.update())
            futures.append(future)
        outcomes = [
            RunOutcome(failed_record(s, f, 0.0)) if isinstance(f, str) else f.result()
            for s, f in zip(specs, futures, strict=True)
        ]
    records = []
    for spec, outcome in zip(specs, outcomes, strict=True):
        record = outcome.record
        record.setdefault("condition", None if spec.condition is None else spec.condition.fields())
        record["max_time_s"] = max_time
        records.append(record)
    return records, fixed


def failed(record: Record) -> bool:
    """A run failed: an error, no figures, or not FINISHED in time (a run capped by --max-time need not)."""
    if record.get("error") is not None or record.get("rms_m") is None:
        return True
    return not record["completed"] and record.get("max_time_s") is None


@dataclass(frozen=True, slots=True)
class _Grid:
    """Per condition and controller: the mean over seeds of a figure (inf when a run failed)."""

    by_seed: dict[tuple[str, str], list[float]]

    @classmethod
    def of(cls, records: Sequence[Record], key: str) -> _Grid:
        by_seed: dict[tuple[str, str], list[float]] = {}
        for r in records:
            value = r.get(key)
            by_seed.setdefault((r["condition"]["name"], r["controller"]), []).append(
                math.inf if value is None or failed(r) else float(value)
            )
        return cls(by_seed)

    def mean(self, condition: str, controller: str, seed: int | None = None) -> float:
        values = self.by_seed.get((condition, controller), [])
        if seed is not None:
            values = values[seed : seed + 1]
        return statistics.fmean(values) if values else math.nan


def _ratio(a: float, b: float) -> float:
    """a / b; NaN where the reference b failed (inf) or is missing, inf where only a failed."""
    if math.isnan(a) or math.isnan(b) or math.isinf(b):
        return math.nan
    return a / b if b > 0 else math.inf


def _stats(values: Sequence[float]) -> dict[str, float]:
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return {"median": math.nan, "worst": math.nan}
    return {"median": statistics.median(finite), "worst": max(finite)}


def summarise_suite(records: Sequence[Record], controllers: Sequence[str]) -> dict[str, Any]:
    """Per controller: RMS (median, worst over conditions), its ratios to oracle, ekf-icr and naive per
    condition (median, worst, and the median per seed for the spread), parameter errors per source."""
    conditions = list(dict.fromkeys(r["condition"]["name"] for r in records))
    seeds = sorted({r["seed"] for r in records})
    rms = _Grid.of(records, "rms_m")
    out: dict[str, Any] = {"conditions": len(conditions), "seeds": len(seeds), "controllers": {}}
    for k in controllers:
        row: dict[str, Any] = {
            "rms_m": _stats([rms.mean(c, k) for c in conditions]),
            "failed": sum(1 for r in records if r["controller"] == k and failed(r)),
        }
        for ref in ("oracle", "ekf-icr", "naive"):
            if ref not in controllers:
                continue
            ratios = [_ratio(rms.mean(c, k), rms.mean(c, ref)) for c in conditions]
            stats = _stats(ratios)
            worst = max(
                range(len(conditions)), key=lambda i: -math.inf if math.isnan(ratios[i]) else ratios[i]
            )
            stats["worst_condition"] = conditions[worst]
            stats["median_per_seed"] = [
                _stats([_ratio(rms.mean(c, k, s), rms.mean(c, ref, s)) for c in conditions])["median"]
                for s in range(len(seeds))
            ]
            row[f"to_{ref}"] = stats
        row["parameters"] = _parameter_stats(
            [r for r in records if r["controller"] == k], conditions, "source"
        )
        out["controllers"][k] = row
    predicted = [r for r in records if r["controller"] == "predicted"]
    if predicted:
        out["eq6"] = _parameter_stats(predicted, conditions, "eq6")
    return out


def _parameter_stats(records: Sequence[Record], conditions: Sequence[str], which: str) -> dict[str, Any]:
    """Median and worst over conditions of the per-condition mean parameter error (m)."""
    out = {}
    for key, _label in PARAMETERS:
        per: dict[str, list[float]] = {}
        for r in records:
            errors = (r.get("parameters") or {}).get(which) or {}
            if errors.get(key) is not None:
                per.setdefault(r["condition"]["name"], []).append(errors[key])
        out[key] = _stats([statistics.fmean(per[c]) for c in conditions if c in per])
    return out


def _cm(value: float) -> str:
    return "-" if math.isnan(value) else ("inf" if math.isinf(value) else f"{100 * value:.2f}")


def _x(value: float) -> str:
    return "-" if math.isnan(value) else ("inf" if math.isinf(value) else f"{value:.2f}")


def _spread(values: Sequence[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < 2:
        return ""
    return f" ± {statistics.stdev(finite):.2f}"


def suite_markdown(table: Mapping[str, Any]) -> str:
    """The suite's tables: tracking ratios per controller, then parameter errors per source."""
    lines = [
        "| controller | RMS median [cm] | RMS worst [cm] | / oracle median (± over seeds) | / oracle worst "
        "| / ekf-icr median | / ekf-icr worst | / naive worst | failed runs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k, row in table["controllers"].items():
        cells = [k, _cm(row["rms_m"]["median"]), _cm(row["rms_m"]["worst"])]
        for ref in ("oracle", "ekf-icr"):
            stats = row.get(f"to_{ref}")
            if stats is None:
                cells += ["-", "-"]
                continue
            median = _x(stats["median"]) + (_spread(stats["median_per_seed"]) if ref == "oracle" else "")
            cells += [median, f"{_x(stats['worst'])} ({stats['worst_condition']})"]
        naive = row.get("to_naive")
        cells.append("-" if naive is None else f"{_x(naive['worst'])} ({naive['worst_condition']})")
        cells.append(str(row["failed"]))
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Parameter errors against the true instantaneous virtual robot, RMS over the tracked cycles "
        "turning at |w| >= 0.1 rad/s, median (worst) over conditions [cm]:",
        "",
        "| source | x_o' | y_o' | T' |",
        "|---|---|---|---|",
    ]
    sources = [(k, row["parameters"]) for k, row in table["controllers"].items()]
    if "eq6" in table:
        sources.append(("raw Eq. 6 (predicted runs)", table["eq6"]))
    for name, params in sources:
        cells = [f"{_cm(params[key]['median'])} ({_cm(params[key]['worst'])})" for key, _ in PARAMETERS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _json_ready(value: Any) -> Any:
    """The summary with non-finite numbers as None (JSON has no inf or NaN)."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def suite_targets(table: Mapping[str, Any], suite: str = "robust") -> list[TargetCheck]:
    """Issue 22's targets for `predicted` in the suite (the robust one keeps issue 12's bound on naive)."""
    rows = table["controllers"]
    p = rows.get("predicted")
    if p is None:
        return []
    checks = []

    def ratio(ref: str, which: str, limit: float, text: str) -> None:
        stats = p.get(f"to_{ref}")
        if stats is not None:
            where = f" ({stats['worst_condition']})" if which == "worst" else ""
            checks.append(TargetCheck(text, f"{_x(stats[which])}{where}", stats[which] <= limit))

    if suite == "hard":
        ratio("ekf-icr", "median", 0.85, "predicted / ekf-icr median <= 0.85")
        ratio("ekf-icr", "worst", 1.0, "predicted / ekf-icr worst <= 1.0")
        return checks
    ratio("ekf-icr", "median", 0.97, "predicted / ekf-icr median <= 0.97")
    ratio("ekf-icr", "worst", 1.10, "predicted / ekf-icr worst <= 1.10")
    ratio("oracle", "median", 1.03, "predicted / oracle median <= 1.03")
    ratio("naive", "worst", 0.5, "predicted / naive <= 0.5 in every condition")
    if "eq6" in table:
        for key, label in (("x_rms_m", "x_o'"), ("tread_rms_m", "T'")):
            ours, raw = p["parameters"][key]["median"], table["eq6"][key]["median"]
            checks.append(
                TargetCheck(
                    f"predicted {label} error <= 0.5 x raw Eq. 6's (median over conditions)",
                    f"{_cm(ours)} / {_cm(raw)} cm = {_x(_ratio(ours, raw))}",
                    ours <= 0.5 * raw,
                )
            )
    return checks


def condition_markdown(records: Sequence[Record], controllers: Sequence[str]) -> str:
    """One row per condition: each controller's RMS and the ratios oracle / ekf-icr (how far ahead the
    oracle is: how much a parameter source can gain), predicted / ekf-icr and predicted / oracle;
    empty without an oracle and an ekf-icr."""
    if "oracle" not in controllers or "ekf-icr" not in controllers:
        return ""
    rms = _Grid.of(records, "rms_m")
    conditions = list(dict.fromkeys(r["condition"]["name"] for r in records))
    pairs = [("oracle", "ekf-icr")] + ([("predicted", "ekf-icr"), ("predicted", "oracle")]
                                       if "predicted" in controllers else [])
    head = ["condition", *controllers, *(f"{a} / {b}" for a, b in pairs)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in conditions:
        cells = [c, *(_cm(rms.mean(c, k)) for k in controllers),
                 *(_x(_ratio(rms.mean(c, a), rms.mean(c, b))) for a, b in pairs)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
