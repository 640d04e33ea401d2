"""`vtrack bench`: real lockstep runs on a tiny grid (JSON schema, table, reproducibility across worker
processes, failures reported), bad names refused, the report's arithmetic on synthetic records, --perf."""

from __future__ import annotations

import contextlib
import io
import json
import math
import sys

import pytest

from firmware_protocol.busload import bus_load
from harness.benchreport import markdown_table, plot_paths, summary, target_checks, targets_markdown
from harness.benchrun import RunSpec, run_one
from station.main import main
from vtrack.errors import VtrackError

TINY = ["bench", "--scenarios", "slope", "--controllers", "naive", "predicted", "--seeds", "1",
        "--max-time", "2"]
RUN_KEYS = {"scenario", "controller", "seed", "rms_m", "max_m", "heading_rms_rad", "completed", "error",
            "effort_mps", "saturation_s"}
VOLATILE = {"wall_s"}  # the only field that depends on the machine


def _record(scenario: str, controller: str, seed: int, rms: float | None, *, error: str | None = None):
    figures = None if rms is None else {"rms_m": rms, "max_m": 2 * rms, "final_m": rms,
                                        "heading_rms_rad": 0.01, "effort_mps": 0.3, "effort_rate_mps2": 0.5,
                                        "saturation_s": 0.0}
    base = {"scenario": scenario, "controller": controller, "seed": seed, "completed": error is None,
            "error": error}
    return {**base, **(figures or dict.fromkeys(("rms_m", "max_m", "final_m", "heading_rms_rad", "effort_mps",
                                                 "effort_rate_mps2", "saturation_s")))}


@pytest.fixture(scope="module")
def tiny_in_process(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, str]:
    path = tmp_path_factory.mktemp("bench") / "bench.json"
    out = _run_main([*TINY, "--workers", "1", "--json", str(path)])
    return json.loads(path.read_text()), out


def _run_main(argv: list[str]) -> str:
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(argv)
    assert code == 0, buffer.getvalue()
    return buffer.getvalue()


def test_tiny_grid_writes_the_json_schema_and_the_markdown_table(tiny_in_process) -> None:
    document, out = tiny_in_process
    runs = document["runs"]
    assert [(r["scenario"], r["controller"], r["seed"]) for r in runs] == [("slope", "naive", 0),
                                                                         ("slope", "predicted", 0)]
    for run in runs:
        assert set(run) >= RUN_KEYS
        assert run["error"] is None, run["error"]
        assert isinstance(run["completed"], bool) and not run["completed"]  # stopped at --max-time 2
        assert 0.0 < run["rms_m"] <= run["max_m"] < 0.5 and math.isfinite(run["heading_rms_rad"])
        assert run["sim_time_s"] == pytest.approx(2.0, abs=0.02)
    assert set(document["summary"]["slope"]) == {"naive", "predicted"}
    assert document["seeds"] == 1 and document["controllers"] == ["naive", "predicted"]
    assert "| scenario | controller | RMS [cm] |" in out
    assert "| slope | naive |" in out and "| slope | predicted |" in out
    assert "| slope: predicted RMS <= 0.5 x naive |" in out
    assert "(not the full grid)" in out


def test_runs_are_reproducible_across_spawned_workers_and_plot(tiny_in_process, tmp_path) -> None:
    reference, _ = tiny_in_process
    path, figure = tmp_path / "bench.json", tmp_path / "bench.png"
    out = _run_main([*TINY, "--workers", "2", "--json", str(path), "--plot", str(figure)])
    runs = json.loads(path.read_text())["runs"]
    strip = [{k: v for k, v in r.items() if k not in VOLATILE} for r in runs]
    assert strip == [{k: v for k, v in r.items() if k not in VOLATILE} for r in reference["runs"]]
    assert figure.stat().st_size > 10_000 and figure.read_bytes()[:4] == b"\x89PNG"
    assert f"figure: {figure}" in out


@pytest.mark.parametrize(("option", "name", "valid"), [
    ("--scenarios", "spiral", "valid scenarios: circle, figure-eight, s-curve, square, slope, demo"),
    ("--controllers", "magic", "valid controllers: naive, pure-pursuit, fixed, ekf-icr, predicted, oracle"),
])
def test_unknown_names_are_refused_listing_the_valid_ones(option, name, valid, capsys) -> None:
    assert main(["bench", option, name]) == 2
    err = capsys.readouterr().err
    assert f"unknown {option[2:-1]} '{name}'" in err and valid in err


def test_a_run_that_raises_is_a_failed_record_with_its_error() -> None:
    outcome = run_one(RunSpec("slope", "no-such-controller", 0, max_time=0.5))
    record = outcome.record
    assert record["completed"] is False and record["rms_m"] is None
    assert "no-such-controller" in record["error"]
    table = markdown_table([record])
    assert "| slope | no-such-controller | n/a |" in table and "0/1 |" in table
    assert "Failed runs:\n- slope / no-such-controller / seed 0:" in table


def test_summary_is_mean_and_spread_over_seeds_with_failures_counted() -> None:
    records = [_record("circle", "naive", 0, 0.04), _record("circle", "naive", 1, 0.06),
               _record("circle", "predicted", 0, 0.01), _record("circle", "predicted", 1, None, error="boom")]
    cell = summary(records)["circle"]
    spread = pytest.approx(math.sqrt(2) / 100)
    assert cell["naive"]["rms_m"] == {"mean": pytest.approx(0.05), "spread": spread, "n": 2}
    predicted = cell["predicted"]
    assert (predicted["runs"], predicted["completed"], predicted["failed"]) == (2, 1, 1)
    assert "| circle | naive | 5.00 ± 1.41 |" in markdown_table(records)
    assert "| circle | predicted | 1.00 ± 0.00 |" in markdown_table(records)


def test_targets_are_checked_against_the_issue() -> None:
    records = []
    for controller, rms in (("naive", 0.05), ("pure-pursuit", 0.02), ("ekf-icr", 0.012), ("predicted", 0.015),
                            ("oracle", 0.01)):
        records += [_record("figure-eight", controller, seed, rms) for seed in range(2)]
    checks = {c.target: c for c in target_checks(records, 200.0, full_grid=True)}
    assert checks["figure-eight: predicted RMS <= 0.5 x naive"].met is True  # 0.30
    assert checks["figure-eight: predicted RMS <= 0.7 x pure-pursuit"].met is False  # 0.75
    assert checks["figure-eight: predicted RMS <= 1.3 x oracle"].met is False  # 1.5
    assert checks["figure-eight: predicted RMS <= ekf-icr"].met is False
    assert checks["figure-eight: predicted RMS <= 2 cm"].met is True
    assert checks["whole default bench <= 180 s"].met is False
    assert checks["figure-eight: predicted RMS <= 0.7 x pure-pursuit"].measured == "1.50 / 2.00 cm = 0.75"
    records.append(_record("figure-eight", "oracle", 2, None, error="diverged"))
    failed = {c.target: c for c in target_checks(records, None, full_grid=False)}
    assert failed["figure-eight: predicted RMS <= 1.3 x oracle"].measured == "oracle: a run failed"
    table = targets_markdown(list(failed.values()))
    assert "| figure-eight: predicted RMS <= 2 cm | 1.50 cm | met |" in table


def test_plot_without_matplotlib_says_how_to_install_it(monkeypatch, tmp_path) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # what a missing package looks like to import
    with pytest.raises(VtrackError, match=r"pip install 'vtrack\[plot\]'"):
        plot_paths(tmp_path / "x.png", {}, {})


def test_perf_prints_every_figure_with_its_target(capsys) -> None:
    assert main(["bench", "--perf"]) == 0
    out = capsys.readouterr().out
    for phase in ("| estimation |", "| prediction |", "| control |", "estimation + prediction + control",
                  "bare filterpy KalmanFilter", "lockstep, simulator + vehicle-service loop",
                  "frames through a python-can virtual bus", "the same frames handed over directly",
                  "the simulator alone", "| simulator |", "| loop read |", "| loop update |",
                  "| loop write |", "| lockstep bookkeeping |", "| **step** |"):
        assert phase in out
    for bitrate in (500e3, 1e6):
        load = bus_load(bitrate)
        assert (f"| {bitrate / 1e3:g} kbit/s | {load.frames_per_s:g} | {load.total_bits_per_s:.0f} | "
                f"{load.fraction:.1%} |") in out
