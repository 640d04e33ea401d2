"""`vtrack bench --suite robust`: the design's balance, the conditions reaching the simulator and the
service, the summary's arithmetic on synthetic records, bad names refused, one tiny real run."""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
from collections import Counter

import numpy as np
import pytest

from harness.benchrun import RunSpec, run_one
from harness.conditions import FACTORS, SERVICE_POSE_LATENCY_S, Condition, design_balance, robust_design
from harness.suite import (
    condition_markdown,
    predictor_changes,
    suite_conditions,
    suite_markdown,
    suite_targets,
    summarise_suite,
)
from sim.sensors import SensorNoise, Sensors
from station.main import main
from vtrack.metrics import parameter_errors


def test_the_design_is_balanced_covers_every_pair_and_is_deterministic() -> None:
    design = robust_design()
    assert len(design) >= 40 and [c.name for c in design] == [f"r{k:02d}" for k in range(1, len(design) + 1)]
    for name, counts in design_balance(design).items():
        assert len(set(counts.values())) == 1, (name, counts)  # every level equally often
    for a, b in itertools.combinations(FACTORS, 2):
        pairs = Counter((getattr(c, a), getattr(c, b)) for c in design)
        assert len(pairs) == len(FACTORS[a]) * len(FACTORS[b]), (a, b)  # every pair of levels appears
    assert robust_design.__wrapped__() == design  # same sample when built again
    assert {"wong", "table"} <= set(FACTORS["plant"]) and {"default", "large"} <= set(FACTORS["crawler"])


def test_a_condition_reaches_the_simulator_and_the_service() -> None:
    c = Condition("x", "square", ground="concrete-to-sand", plant="table", crawler="large", cog_offset=0.03,
                  noise_scale=4.0, drive_lag_s=0.1, pose_latency_s=0.08, gyro_bias=0.005)
    sim = c.sim_config(3)
    base = SensorNoise()
    assert sim.seed == 3 and sim.plant == "table" and sim.drive.lag_tau == 0.1
    assert sim.vehicle.gauge == 0.40 and sim.vehicle.cog_offset == 0.03
    assert sim.noise.pose_xy == 4 * base.pose_xy and sim.noise.belt_speed == 4 * base.belt_speed
    assert sim.noise.pose_latency == 0.08 and sim.noise.gyro_bias_z == 0.005 and sim.noise.gyro_bias == 0.0
    assert {r.ground.name for r in sim.ground_layout().regions} == {"dry_sand"}
    service = c.bridge_config()
    assert service.vehicle.gauge == 0.40 and service.vehicle.cog_offset == 0.0  # only the simulator knows
    assert service.sensors.pose_latency_s == SERVICE_POSE_LATENCY_S


def test_the_hard_suite_is_registered_with_its_own_conditions() -> None:
    hard = suite_conditions("hard")
    assert [c.name for c in hard] == [f"h{k:02d}" for k in range(1, len(hard) + 1)] and len(hard) >= 6
    assert suite_conditions("robust") == robust_design()
    for c in hard:  # every condition reaches the simulator: the steep table where asked, its ground
        sim = c.sim_config(0)
        assert sim.plant == c.plant and sim.plant_table == c.plant_table
        assert sim.table().ground("dry_sand") is not None if c.plant == "table" else True
        assert c.noise_scale >= 3.0  # noisy sensors are part of what makes them hard (conditions.py)


def test_the_per_condition_table_shows_the_oracles_gap() -> None:
    records = [{"condition": {"name": "h01"}, "controller": k, "seed": 0, "rms_m": v, "error": None,
                "completed": True} for k, v in (("ekf-icr", 0.02), ("oracle", 0.01), ("predicted", 0.015))]
    table = condition_markdown(records, ["ekf-icr", "oracle", "predicted"])
    assert "| oracle / ekf-icr | predicted / ekf-icr | predicted / oracle |" in table
    assert "| h01 | 2.00 | 1.00 | 1.50 | 0.50 | 0.75 | 1.50 |" in table
    assert condition_markdown(records, ["predicted"]) == ""


def test_the_gyro_carries_the_constant_yaw_bias() -> None:
    noise = SensorNoise.exact()
    sensors = Sensors(SensorNoise(**{**{f: getattr(noise, f) for f in noise.__dataclass_fields__},
                                     "gyro_bias_z": 0.005}),
                      np.random.default_rng(0), ticks_per_metre=20000.0, slope_rad=0.0)
    assert sensors.gyro([0.0] * 20, 200.0).rate_z == 0.005


def test_parameter_errors_count_only_turning_samples_and_clip_the_truth() -> None:
    truth = np.array([[0.03, 0.0, 0.4], [0.03, 0.0, 0.4], [5.0, 0.0, 0.4], [np.nan] * 3])
    omega = np.array([0.5, -0.5, 0.5, 0.0])
    robots = np.array([[0.04, 0.0, 0.38], [0.02, 0.0, 0.42], [0.5, 0.0, 0.4], [0.0, 0.0, 0.4]])
    e = parameter_errors(truth, omega, robots, x_bound=0.5, y_bound=0.25, tread_bounds=(0.15, 1.5))
    assert e["samples"] == 3  # the last sample does not turn
    assert e["x_rms_m"] == pytest.approx(math.sqrt(2 * 0.01**2 / 3))  # the truth 5 m clipped to 0.5 m
    assert e["tread_rms_m"] == pytest.approx(math.sqrt(2 * 0.02**2 / 3)) and e["y_rms_m"] == 0.0


def test_parameter_errors_weighed_by_the_turn_rate_count_the_fast_turns() -> None:
    truth = np.array([[0.03, 0.0, 0.4], [0.03, 0.0, 0.4], [0.03, 0.0, 0.4]])
    omega = np.array([0.2, 2.0, 0.05])
    robots = np.array([[0.13, 0.0, 0.4], [0.04, 0.0, 0.4], [1.0, 0.0, 0.4]])
    bounds = {"x_bound": 0.5, "y_bound": 0.25, "tread_bounds": (0.15, 1.5)}
    plain = parameter_errors(truth, omega, robots, **bounds)
    weighted = parameter_errors(truth, omega, robots, **bounds, omega_weighted=True)
    assert weighted["samples"] == plain["samples"] == 2  # the same samples, w >= 0.1 rad/s
    assert plain["x_rms_m"] == pytest.approx(math.sqrt((0.1**2 + 0.01**2) / 2))
    assert weighted["x_rms_m"] == pytest.approx(math.sqrt((0.04 * 0.1**2 + 4.0 * 0.01**2) / 4.04))


def _record(condition: str, controller: str, seed: int, rms: float | None, x_err: float = 0.01):
    params = {"source": {"x_rms_m": x_err, "y_rms_m": x_err, "tread_rms_m": 2 * x_err, "samples": 10},
              "eq6": {"x_rms_m": 0.02, "y_rms_m": 0.02, "tread_rms_m": 0.04, "samples": 10}}
    return {"condition": {"name": condition}, "controller": controller, "seed": seed, "rms_m": rms,
            "completed": rms is not None, "error": None if rms is not None else "FAULT", "parameters": params}


def test_summary_ratios_per_condition_median_worst_and_failures() -> None:
    rms = {"c1": {"oracle": 0.010, "ekf-icr": 0.011, "naive": 0.040, "predicted": 0.011},
           "c2": {"oracle": 0.020, "ekf-icr": 0.020, "naive": 0.030, "predicted": 0.030},
           "c3": {"oracle": 0.010, "ekf-icr": 0.010, "naive": 0.050, "predicted": None}}
    records = [_record(c, k, seed, v, x_err=0.005 if k == "predicted" else 0.01)
               for c, row in rms.items() for k, v in row.items() for seed in (0, 1)]
    table = summarise_suite(records, ["naive", "ekf-icr", "predicted", "oracle"])
    p = table["controllers"]["predicted"]
    assert p["failed"] == 2
    assert p["to_oracle"]["worst"] == math.inf and p["to_oracle"]["worst_condition"] == "c3"
    assert p["to_oracle"]["median"] == pytest.approx(1.5)  # 1.1, 1.5, inf
    assert p["to_naive"]["median"] == pytest.approx(1.0)  # 0.275, 1.0, inf
    assert p["to_oracle"]["median_per_seed"] == pytest.approx([1.5, 1.5])
    assert table["eq6"]["x_rms_m"]["median"] == 0.02
    checks = {c.target: c for c in suite_targets(table)}
    assert checks["predicted x_o' error <= 0.5 x raw Eq. 6's (median over conditions)"].met  # 0.5 cm / 2 cm
    assert not checks["predicted / oracle median <= 1.03"].met  # 1.5
    hard = {c.target: c for c in suite_targets(table, "hard")}
    assert set(hard) == {"predicted / ekf-icr median <= 0.85", "predicted / ekf-icr worst <= 1.0"}
    assert "| predicted |" in suite_markdown(table) and "raw Eq. 6" in suite_markdown(table)


def _run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize(("argv", "message"), [
    (["--suite", "sturdy"], "unknown suite 'sturdy'; valid suites: robust, hard"),
    (["--suite", "hard", "--conditions", "r01"],
     "unknown condition 'r01'; valid conditions of the hard suite: h01, h02"),
    (["--suite", "robust", "--conditions", "r01", "r99"], "unknown condition 'r99'; valid conditions of the "
                                                           "robust suite: r01, r02"),
    (["--suite", "robust", "--max-conditions", "0"], "--max-conditions must be >= 1"),
    (["--suite", "robust", "--predictor", "horizon=3"], "valid fields: order, forgetting, horizon_steps"),
    (["--suite", "robust", "--predictor", "horizon_steps=-1"], "horizon_steps must be an integer >= 0"),
    (["--suite", "robust", "--predictor", "plan_regressor=wheels"],
     "plan_regressor must be one of path, belts"),
])
def test_bad_suite_arguments_are_refused_with_the_valid_ones(argv: list[str], message: str) -> None:
    code, _, err = _run_main(["bench", *argv])
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_predictor_changes_take_numbers_and_flags_as_json_and_text_as_it_stands() -> None:
    assert predictor_changes(["plan_prior_std=0.02", "plan_model=true", "plan_regressor=belts"]) == (
        ("plan_prior_std", 0.02), ("plan_model", True), ("plan_regressor", "belts"))


def test_a_tiny_suite_runs_and_writes_the_bench_schema_with_conditions(tmp_path) -> None:
    path = tmp_path / "suite.json"
    code, out, _ = _run_main(["bench", "--suite", "robust", "--conditions", "r01", "--seeds", "1",
                              "--controllers", "naive", "oracle", "--max-time", "2", "--workers", "1",
                              "--json", str(path)])
    assert code == 0 and "suite wall time" in out and "| oracle |" in out
    document = json.loads(path.read_text())
    assert document["suite"] == "robust" and document["conditions"][0]["name"] == "r01"
    assert {"runs", "summary", "targets", "suite_summary"} <= set(document)
    run = document["runs"][0]
    assert run["condition"] == robust_design()[0].fields() and run["max_time_s"] == 2.0
    assert set(run["parameters"]) == {"source", "eq6"}
    oracle = next(r for r in document["runs"] if r["controller"] == "oracle")["parameters"]["source"]
    assert oracle["samples"] == 0 or oracle["x_rms_m"] < 1e-3  # the oracle is the truth (2 s: may not turn)


def test_4x_sensor_noise_does_not_fault_the_vehicle() -> None:
    """r42: 4x the default sensor noise, the localiser 0 ms late where the service assumes 40 ms. Before the
    estimator learnt its sensors' noise online it declared itself lost 0.52 s after the upload, for every
    controller (25 ground-velocity samples in a row outside the gate of its 6 mm/s figure)."""
    condition = next(c for c in robust_design() if c.name == "r42")
    assert condition.noise_scale == 4.0 and condition.pose_latency_s == 0.0
    record = run_one(RunSpec(condition.scenario, "oracle", 0, max_time=3.0, condition=condition)).record
    assert record["final_state"] != "FAULT" and not record["error"], record["error"]
    assert record["rms_m"] < 0.03
