"""`vtrack calibrate` against `vtrack-sim` + `vtrack-bridge` (two processes, udp_multicast CAN, zenoh on
127.0.0.1): it recovers the simulator's known truth, and its profile makes `fixed` track better.

The simulator is set up on dry sand with a known gyro bias, localiser latency and drive lag; the truth of
the virtual robot is paper Eq. 6 on the simulator's true motion (its truth CSV) over the same windows.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from bridge.config import default_config, load_config
from harness.lockstep import Lockstep
from harness.testbench import Bench
from sim.drives import DriveParams
from sim.sensors import SensorNoise
from sim.simulator import SimConfig
from station.main import main
from vtrack.calibration import PhaseData, Plan, build_report, plan_calibration, profile_toml
from vtrack.paths import figure_eight
from vtrack.payload import trajectory_to_payload
from vtrack.vehicle import DEFAULT_VEHICLE

GYRO_BIAS, POSE_LATENCY, DRIVE_LAG, SEED, GROUND = 0.02, 0.06, 0.05, 1, "dry_sand"
SIM_ARGS = ["--ground", GROUND, "--seed", str(SEED), "--gyro-bias", str(GYRO_BIAS), "--pose-latency",
            str(POSE_LATENCY), "--drive-lag", str(DRIVE_LAG)]
# Sensor timeouts for two wall-clock processes on shared, loaded cores: 0.3 s stalls of the simulator were
# seen (a FAULT that would end the calibration with exit 4, as it should on a real crawler).
STALL_TOLERANT_TOML = ("[sensors]\nbelts_timeout_s = 1.0\ngyro_timeout_s = 1.0\n"
                       "ground_velocity_timeout_s = 1.0\npose_timeout_s = 1.2\n")
SHORT = ["--radii", "0.35,0.5", "--speed", "0.25", "--arc", "80", "--standstill", "2", "--straight", "0.6"]


def true_tread(truth: dict[str, np.ndarray], wall: list[float]) -> float:
    """Median T' = (v_r - v_l) / omega (paper Eq. 6) of the simulator's true motion within a wall window."""
    rows = (truth["wall"] >= wall[0]) & (truth["wall"] <= wall[1])
    return float(np.median((truth["v_r"][rows] - truth["v_l"][rows]) / truth["omega"][rows]))


def figure_eight_rms(config: object) -> float:
    noise = SensorNoise(pose_latency=POSE_LATENCY, gyro_bias_z=GYRO_BIAS)
    sim = SimConfig(ground=GROUND, seed=SEED, noise=noise, drive=DriveParams(lag_tau=DRIVE_LAG))
    trajectory = figure_eight(2.0, 0.3)
    with Lockstep(sim, config, "fixed", transport="direct") as ls:
        while ls.loop.not_ready() is not None:
            ls.step()
        ls.upload(trajectory_to_payload(trajectory))
        result = ls.run(ls.t + trajectory.duration + 10.0)
    assert result.completed, result.faults
    return result.rms_m


def test_calibrate_recovers_the_simulators_truth_and_its_profile_tracks_better(tmp_path: Path) -> None:
    (tmp_path / "bridge.toml").write_text(STALL_TOLERANT_TOML)
    report_path, profile_path, plot_path = (tmp_path / n for n in ("report.json", "profile.toml", "r.png"))
    bridge_args = ["--config", str(tmp_path / "bridge.toml")]
    with Bench(tmp_path, sim_args=SIM_ARGS, bridge_args=bridge_args).start() as bench:
        bench.wait_ready(60.0)
        code = main(["calibrate", "--connect", f"tcp/127.0.0.1:{bench.zenoh_port}", *SHORT, "--area", "3,3",
                     "--json", str(report_path), "--out", str(profile_path), "--plot", str(plot_path)])
        truth = bench.truth()
    assert code == 0, bench.log_tail()
    report = json.loads(report_path.read_text())
    print(f"\ncalibrated: gyro bias {report['gyro_bias_rad_s']:.5f} (true {GYRO_BIAS}) rad/s, pose latency "
          f"{1e3 * report['pose_latency_s']:.1f} (true {1e3 * POSE_LATENCY:.0f}) ms, drive lag "
          f"{1e3 * report['drive_lag_s']:.1f} (lag_tau {1e3 * DRIVE_LAG:.0f}) ms")
    assert report["unreliable"] == [] and report["problems"] == []
    assert report["gyro_bias_rad_s"] == pytest.approx(GYRO_BIAS, rel=0.2)
    assert report["pose_latency_s"] == pytest.approx(POSE_LATENCY, abs=0.010)
    assert report["drive_lag_s"] == pytest.approx(DRIVE_LAG, abs=0.020)
    assert 0.8 < report["belt_scale"] < 1.1 and report["ticks_per_metre"] > 0  # slip on sand: below 1
    assert set(report["noise"]) >= {"gyro_z_rad_s", "accel_mps2", "belt_speed_mps", "pose_m_rad"}
    assert len(report["accel_bias_mps2"]) == 3
    assert [(r["radius_m"], r["direction"]) for r in report["virtual_robot"]] == [
        (0.35, "ccw"), (0.35, "cw"), (0.5, "ccw"), (0.5, "cw")]
    for row in report["virtual_robot"]:
        true = true_tread(truth, row["window_wall"])
        print(f"circle {row['radius_m']} m {row['direction']}: T' {row['tread_m']:.4f} m (true {true:.4f}), "
              f"x_o' {row['x_m']:+.4f}, y_o' {row['y_m']:+.4f}, {row['samples']} samples")
        assert row["tread_m"] == pytest.approx(true, rel=0.10)
        assert row["samples"] >= 10 and row["spread"]["tread_m"] < 0.1 * row["tread_m"]
    assert plot_path.stat().st_size > 10_000
    # The profile is what `vtrack-bridge --config` loads, and `fixed` with it beats `fixed` with the defaults.
    profile = load_config(profile_path)
    assert profile.sensors.pose_latency_s == pytest.approx(report["pose_latency_s"], abs=1e-4)
    assert profile.radius_table is not None and len(profile.radius_table.curvatures) == 4
    default_rms, calibrated_rms = figure_eight_rms(default_config()), figure_eight_rms(profile)
    print(f"figure-eight on {GROUND}, fixed: defaults RMS {1e3 * default_rms:.1f} mm, calibrated profile "
          f"{1e3 * calibrated_rms:.1f} mm ({1 - calibrated_rms / default_rms:.0%} better)")
    assert calibrated_rms <= 0.7 * default_rms


def test_a_run_that_ends_stopped_stops_the_calibration_with_exit_4(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bridge.toml").write_text(STALL_TOLERANT_TOML)
    with Bench(tmp_path, bridge_args=["--config", str(tmp_path / "bridge.toml")]).start() as bench:
        bench.wait_ready(60.0)
        codes: list[int] = []
        worker = threading.Thread(target=lambda: codes.append(main(
            ["calibrate", "--connect", f"tcp/127.0.0.1:{bench.zenoh_port}", *SHORT])))
        worker.start()
        bench.wait_telemetry(lambda s: (s.get("program") or {}).get("kind") == "belts", 60.0)
        assert bench.command("estop")["accepted"]  # someone else presses the e-stop
        worker.join(60.0)
        assert not worker.is_alive()
        bench.wait_state({"STOPPED"}, 10.0)  # and the vehicle stays stopped
    assert codes == [4]
    err = capsys.readouterr().err
    assert "standstill: belt program 0001-" in err
    assert "ended STOPPED: estop command; the vehicle is stopped" in err


def test_radii_below_the_minimum_and_circles_leaving_the_area_are_refused_before_anything_moves(
        capsys: pytest.CaptureFixture[str]) -> None:
    # No vehicle, no router: the refusal comes before any connection is made.
    assert main(["calibrate", "--connect", "tcp/127.0.0.1:9", "--radii", "0.1,0.6"]) == 2
    assert ("refused before anything moved: radius 0.1 m is below the feasible minimum 0.125 m at 0.2 m/s"
            in capsys.readouterr().err)
    assert main(["calibrate", "--connect", "tcp/127.0.0.1:9", "--radii", "1.2", "--area", "3,3"]) == 2
    assert "the calibration would leave the area 3 x 3 m" in capsys.readouterr().err
    assert main(["calibrate", "--connect", "tcp/127.0.0.1:9", "--radii", "0.3", "--speed", "0.95"]) == 2
    assert "below the feasible minimum 2.375 m at 0.95 m/s" in capsys.readouterr().err


def test_poor_fits_are_named_and_left_out_of_the_profile() -> None:
    plan = plan_calibration(DEFAULT_VEHICLE, speed=0.3, radii=[0.3], arc_deg=90, standstill_s=2)
    report = build_report(plan, synthetic(plan))
    assert report["unreliable"] == ["biases", "virtual_robot 0.3 m cw"]
    assert "standstill: the belts moved (> 0.02 m/s): biases unreliable" in report["problems"]
    assert any(p.startswith("circle 0.3 m cw: 3 turning samples (at least 10 needed)")
               for p in report["problems"])
    profile = profile_toml(report, vehicle_id="crawler1", pose_timeout_s=0.25)
    config = load_config(text=profile)  # still a profile the service takes
    assert "gyro_bias_rad_s" not in profile and "pose_latency_s = 0.050" in profile
    assert config.radius_table is not None and config.radius_table.curvatures == (1 / 0.3,)


def synthetic(plan: Plan) -> dict[str, PhaseData]:
    """Telemetry of an ideal crawler (pose latency 50 ms) that moved at standstill and whose cw circle
    was hardly seen."""
    rng = np.random.default_rng(0)
    data = {name: PhaseData() for name in (p.name for p in plan.phases)}
    t = np.arange(0.0, 2.0, 0.005)
    data["standstill"].raw = {"gyro": [[x, 0, 0, 0.01 + 0.003 * rng.standard_normal()] for x in t],
                              "accel": [[x, 0, 0, 9.81] for x in t], "speeds": [[x, 0.05, 0.05] for x in t]}
    phase = next(p for p in plan.phases if p.name == "latency")
    t = np.arange(0.0, phase.program.duration, 0.005)
    rate = 0.8 * np.sin(2 * math.pi * 0.75 * t)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * 0.005)])
    fixes = np.arange(0.3, phase.program.duration, 0.05)
    data["latency"].raw = {"gyro": [[x, 0, 0, w] for x, w in zip(t, rate, strict=True)],
                           "pose": [[x, 0, 0, float(np.interp(x - 0.05, t, heading))] for x in fixes]}
    circles = next(p for p in plan.phases if p.circles)
    for c, count in zip(circles.circles, (30, 3), strict=True):
        for x in np.linspace(c.t_from, c.t_to, count):
            data[circles.name].add({"wall": x, "program": {"t": x},
                                    "virtual": {"measured": {"x": 0.04, "y": 0.01, "tread": 0.33}}})
    return data
