"""ICR EKF (Pentzer et al. 2014): model consistent with Eq. 6, convergence, tracking, hold, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.icr_ekf import IcrEkf, IcrEkfConfig, icr_jacobian, icr_motion
from vtrack.kinematics import Motion, VirtualRobot, virtual_robot

DT = 0.01
GAUGE_ROBOT = VirtualRobot(0.0, 0.0, 0.25)


def motion(t: float, robot: VirtualRobot, rng: np.random.Generator | None = None, speed: float = 0.3
           ) -> Motion:
    """Exact motion realising `robot` while turning CCW then CW (inverse of paper Eq. 6)."""
    w = 0.6 * math.sin(0.5 * t)
    v_r, v_l = speed + w * robot.tread / 2, speed - w * robot.tread / 2
    v_ox, v_oy = speed + w * robot.y, -w * robot.x
    if rng is not None:
        v_ox, v_oy, w = v_ox + rng.normal(0, 0.005), v_oy + rng.normal(0, 0.005), w + rng.normal(0, 0.005)
    return Motion(t, v_ox, v_oy, w, v_l, v_r)


def test_model_is_eq6_inverted() -> None:
    robot = VirtualRobot(0.04, -0.02, 0.42)
    state = np.array([robot.y + robot.tread / 2, robot.y - robot.tread / 2, robot.x])
    v_ox, v_oy, w = icr_motion(state, v_r=0.5, v_l=0.2)
    measured = virtual_robot(v_ox, v_oy, w, 0.5, 0.2)
    assert (measured.x, measured.y, measured.tread) == pytest.approx((robot.x, robot.y, robot.tread))


def test_jacobian_matches_finite_differences() -> None:
    state, v_r, v_l = np.array([0.2, -0.25, 0.03]), 0.45, 0.1
    eps = 1e-7
    numeric = np.column_stack([
        (icr_motion(state + eps * e, v_r, v_l) - icr_motion(state - eps * e, v_r, v_l)) / (2 * eps)
        for e in np.eye(3)
    ])
    assert icr_jacobian(state, v_r, v_l) == pytest.approx(numeric, abs=1e-6)


def test_converges_to_a_constant_robot_from_the_gauge_prior() -> None:
    truth = VirtualRobot(0.05, 0.015, 0.45)
    ekf = IcrEkf(GAUGE_ROBOT)
    rng = np.random.default_rng(2)
    for i in range(3000):
        estimate = ekf.update(motion(i * DT, truth, rng))
    assert estimate.x == pytest.approx(truth.x, abs=0.005)
    assert estimate.y == pytest.approx(truth.y, abs=0.005)
    assert estimate.tread == pytest.approx(truth.tread, abs=0.01)


def test_tracks_a_change_of_ground_within_two_seconds() -> None:
    concrete, sand = VirtualRobot(0.02, 0.0, 0.35), VirtualRobot(0.06, 0.02, 0.55)
    ekf = IcrEkf(concrete)
    rng = np.random.default_rng(5)
    for i in range(1500):
        ekf.update(motion(i * DT, concrete, rng))
    # The switch at t = 15 s is at |w| = 0.56 rad/s; by 17 s the estimate has followed.
    for i in range(1500, 1700):
        estimate = ekf.update(motion(i * DT, sand, rng))
    assert estimate.x == pytest.approx(sand.x, abs=0.01)
    assert estimate.tread == pytest.approx(sand.tread, abs=0.03)


def test_holds_while_driving_straight_with_longitudinal_slip() -> None:
    ekf = IcrEkf(GAUGE_ROBOT)
    for i in range(500):
        ekf.update(motion(i * DT, VirtualRobot(0.03, 0.0, 0.4)))
    before = ekf.robot
    for i in range(500, 800):  # straight, belts 5 % faster than the ground: y_o' = -slip / w -> infinity
        estimate = ekf.update(Motion(i * DT, 0.285, 0.0, 0.001, 0.3, 0.3))
    assert estimate == before


def test_an_outlier_is_rejected() -> None:
    truth = VirtualRobot(0.05, 0.0, 0.45)
    ekf = IcrEkf(truth)
    for i in range(1000):
        ekf.update(motion(i * DT, truth))
    before = ekf.robot
    bad = motion(10.0, truth)
    ekf.update(Motion(bad.t, bad.v_ox, bad.v_oy + 0.5, bad.omega, bad.v_l, bad.v_r))
    assert ekf.rejected == 1
    assert ekf.robot.x == pytest.approx(before.x, abs=1e-3)


finite = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite), min_size=1, max_size=50))
def test_estimate_is_bounded_and_finite_for_any_motion(samples: list[tuple[float, ...]]) -> None:
    config = IcrEkfConfig(x_bound=0.3, y_bound=0.2, tread_bounds=(0.2, 1.0))
    ekf = IcrEkf(GAUGE_ROBOT, config)
    for i, (v_ox, v_oy, w, v_l, v_r) in enumerate(samples):
        robot = ekf.update(Motion(i * DT, v_ox, v_oy, w, v_l, v_r))
        assert abs(robot.x) <= 0.3 + 1e-12 and abs(robot.y) <= 0.2 + 1e-12
        assert 0.2 - 1e-12 <= robot.tread <= 1.0 + 1e-12


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(VtrackError, match="process_std"):
        IcrEkfConfig(process_std=0.0)
    with pytest.raises(VtrackError, match="measurement_std"):
        IcrEkfConfig(measurement_std=(0.01, 0.01))
    with pytest.raises(NonFiniteError):
        Motion(0.0, 0.0, math.inf, 0.0, 0.0, 0.0)
