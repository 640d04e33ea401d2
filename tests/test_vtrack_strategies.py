"""The benchmark's named strategies: wiring, identifying the fixed robot, closed loop on a slipping plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vtrack.controllers import VirtualRobotController
from vtrack.errors import VtrackError
from vtrack.geometry import Pose2D
from vtrack.kinematics import Motion, VirtualRobot
from vtrack.paths import figure_eight
from vtrack.pure_pursuit import RegulatedPurePursuit
from vtrack.strategies import (
    STRATEGY_NAMES,
    FixedParameters,
    IcrEkfParameters,
    OracleParameters,
    PredictedParameters,
    identify_fixed_robot,
    make_strategy,
)
from vtrack.vehicle import DEFAULT_VEHICLE

GAUGE_ROBOT = VirtualRobot(0.0, 0.0, DEFAULT_VEHICLE.gauge)
CALIBRATED = VirtualRobot(0.03, 0.005, 0.38)


def test_each_name_builds_its_source_and_controller() -> None:
    kinds = {"naive": FixedParameters, "pure-pursuit": FixedParameters, "fixed": FixedParameters,
             "ekf-icr": IcrEkfParameters, "predicted": PredictedParameters, "oracle": OracleParameters}
    assert set(kinds) == set(STRATEGY_NAMES)
    still = Motion(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for name in STRATEGY_NAMES:
        strategy = make_strategy(name, DEFAULT_VEHICLE, fixed_robot=CALIBRATED)
        assert strategy.name == name and isinstance(strategy.source, kinds[name])
        expected = RegulatedPurePursuit if name == "pure-pursuit" else VirtualRobotController
        assert isinstance(strategy.controller, expected)
        # Before any motion every source but "fixed" controls with the ideal differential drive.
        assert strategy.source.update(still) == (CALIBRATED if name == "fixed" else GAUGE_ROBOT)


def test_unknown_names_and_a_missing_fixed_robot_are_refused() -> None:
    with pytest.raises(VtrackError, match="valid: naive, pure-pursuit, fixed, ekf-icr, predicted, oracle"):
        make_strategy("mpc", DEFAULT_VEHICLE)
    with pytest.raises(VtrackError, match="fixed_robot"):
        make_strategy("fixed", DEFAULT_VEHICLE)
    with pytest.raises(VtrackError, match="tread"):
        FixedParameters(VirtualRobot(0.0, 0.0, -0.1))


def test_oracle_returns_the_truth_clipped_to_a_steerable_robot() -> None:
    oracle = OracleParameters(GAUGE_ROBOT, x_bound=0.5, y_bound=0.5, tread_bounds=(0.15, 1.5))
    still = Motion(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    oracle.set_truth(VirtualRobot(0.04, -0.01, 0.41))
    assert oracle.update(still) == VirtualRobot(0.04, -0.01, 0.41)
    oracle.set_truth(VirtualRobot(-7.0, 3.0, -2.0))  # Eq. 6 of a nearly straight true motion
    assert oracle.update(still) == VirtualRobot(-0.5, 0.5, 0.15)
    oracle.reset()
    assert oracle.update(still) == GAUGE_ROBOT


def _calibration_run(robot: VirtualRobot, rng: np.random.Generator) -> list[Motion]:
    """Turning both ways and driving straight, measured with noise."""
    motions = []
    for i in range(3000):
        t = 0.01 * i
        w = 0.8 * math.sin(0.3 * t) if i % 1000 < 700 else 0.0
        v_r, v_l = 0.3 + w * robot.tread / 2, 0.3 - w * robot.tread / 2
        motions.append(Motion(t, 0.3 + w * robot.y - (0.01 if w == 0.0 else 0.0) + rng.normal(0, 0.005),
                              -w * robot.x + rng.normal(0, 0.005), w + rng.normal(0, 0.004), v_l, v_r))
    return motions


def test_identify_fixed_robot_recovers_constant_parameters() -> None:
    robot = identify_fixed_robot(_calibration_run(CALIBRATED, np.random.default_rng(8)))
    assert robot.x == pytest.approx(CALIBRATED.x, abs=0.003)
    assert robot.y == pytest.approx(CALIBRATED.y, abs=0.003)
    assert robot.tread == pytest.approx(CALIBRATED.tread, abs=0.01)


def test_identify_fixed_robot_refuses_runs_without_turns() -> None:
    straight = [Motion(0.01 * i, 0.3, 0.0, 0.0, 0.3, 0.3) for i in range(100)]
    with pytest.raises(VtrackError, match="at least 3"):
        identify_fixed_robot(straight)
    against = [Motion(0.01 * i, 0.3, 0.0, 0.5, 0.35, 0.25) for i in range(100)]  # w > 0 with v_r < v_l
    with pytest.raises(VtrackError, match="tread"):
        identify_fixed_robot(against)


def true_robot(t: float) -> VirtualRobot:
    """A plant whose slip changes smoothly, like ground changing under the vehicle."""
    s = min(1.0, t / 12.0)
    return VirtualRobot(0.01 + 0.05 * s, 0.02 * s, 0.30 + 0.20 * s)


def closed_loop_rms(name: str) -> float:
    """RMS position error of the vehicle centre on a 2 m figure-eight at 0.3 m/s, 100 Hz, exact motion.

    The plant is a rigid body whose belt speeds map to motion through true_robot(t) (inverse of
    paper Eq. 6), integrated with 1 ms substeps; the strategy sees the exact motion every cycle.
    """
    trajectory = figure_eight(2.0, 0.3)
    strategy = make_strategy(name, DEFAULT_VEHICLE, fixed_robot=true_robot(0.0))
    x = y = th = 0.0
    v_l = v_r = 0.0
    errors = []
    for i in range(int(trajectory.duration / 0.01)):
        t = 0.01 * i
        r = true_robot(t)
        w = (v_r - v_l) / r.tread
        motion = Motion(t, 0.5 * (v_r + v_l) + w * r.y, -w * r.x, w, v_l, v_r)
        if isinstance(strategy.source, OracleParameters):
            strategy.source.set_truth(r)
        robot = strategy.source.update(motion)
        out = strategy.controller.command(trajectory, t, Pose2D(x, y, th), robot)
        v_l, v_r = out.command.left, out.command.right
        errors.append(math.hypot(out.error.x, out.error.y))
        for _ in range(10):
            w = (v_r - v_l) / r.tread
            vx, vy = 0.5 * (v_r + v_l) + w * r.y, -w * r.x
            mid = th + 0.0005 * w
            x += 0.001 * (vx * math.cos(mid) - vy * math.sin(mid))
            y += 0.001 * (vx * math.sin(mid) + vy * math.cos(mid))
            th += 0.001 * w
    return math.sqrt(np.mean(np.square(errors)))


@pytest.fixture(scope="module")
def rms() -> dict[str, float]:
    return {name: closed_loop_rms(name) for name in ("naive", "fixed", "ekf-icr", "predicted", "oracle")}


def test_online_parameters_track_a_changing_plant_in_closed_loop(rms: dict[str, float]) -> None:
    assert rms["oracle"] < 0.005
    assert rms["predicted"] < 1.3 * rms["oracle"]  # the target for the benchmark
    assert rms["ekf-icr"] < 1.3 * rms["oracle"]
    assert rms["predicted"] < 0.5 * rms["naive"]
    assert rms["predicted"] < rms["fixed"]  # the robot identified at the start goes out of date
