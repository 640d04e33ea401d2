"""Virtual robot kinematics (paper Section 2, Eqs. 5, 6, 18) checked against rigid-body motion."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.geometry import Pose2D, rotate
from vtrack.kinematics import (
    Motion,
    UnobservableError,
    VirtualRobot,
    advance_pose,
    belt_speeds,
    robot_speeds,
    saturate_belts,
    virtual_robot,
)

speeds = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False)
yaw_rates = st.floats(min_value=0.01, max_value=5.0).flatmap(lambda w: st.sampled_from([w, -w]))


def body_point_velocity(v_ox: float, v_oy: float, omega: float, px: float, py: float) -> tuple[float, float]:
    """Velocity of body point p of a rigid body, in the body frame."""
    return v_ox - omega * py, v_oy + omega * px


@given(v_ox=speeds, v_oy=speeds, omega=yaw_rates, v_r=speeds, v_l=speeds)
def test_virtual_robot_reproduces_belts_and_has_no_lateral_velocity(v_ox, v_oy, omega, v_r, v_l):
    robot = virtual_robot(v_ox, v_oy, omega, v_r, v_l)
    vx, vy = body_point_velocity(v_ox, v_oy, omega, robot.x, robot.y)
    assert vy == pytest.approx(0.0, abs=1e-9)
    # The virtual centre moves forward at the mean belt speed (Eq. 5, first row) ...
    assert vx == pytest.approx(0.5 * (v_r + v_l), abs=1e-9)
    # ... and the belts sit at y_o' -/+ T'/2 on the non-slip line, where the body moves at belt speed.
    right_vx, _ = body_point_velocity(v_ox, v_oy, omega, robot.x, robot.y - robot.tread / 2)
    left_vx, _ = body_point_velocity(v_ox, v_oy, omega, robot.x, robot.y + robot.tread / 2)
    assert right_vx == pytest.approx(v_r, abs=1e-9)
    assert left_vx == pytest.approx(v_l, abs=1e-9)
    if abs(v_r - v_l) > 1e-6:
        v, w = robot_speeds(v_r, v_l, robot.tread)
        assert v == pytest.approx(0.5 * (v_r + v_l), abs=1e-9)
        assert w == pytest.approx(omega, rel=1e-6)


@given(x=speeds, y=speeds, tread=st.floats(min_value=0.05, max_value=2.0),
       v=speeds, omega=st.floats(min_value=-5.0, max_value=5.0))
def test_rigid_body_driven_by_a_known_virtual_robot_is_identified(x, y, tread, v, omega):
    """Belts from Eq. 18 drive a body whose O' is at (x, y): Eq. 6 recovers (x, y, T')."""
    v_r, v_l = belt_speeds(v, omega, tread)
    # Rigid body with O' moving at (v, 0): the centre O = O' - (x, y) moves at (v + w y, -w x).
    v_ox, v_oy = v + omega * y, -omega * x
    if abs(omega) < 1e-3:
        with pytest.raises(UnobservableError):
            virtual_robot(v_ox, v_oy, omega, v_r, v_l)
        return
    robot = virtual_robot(v_ox, v_oy, omega, v_r, v_l)
    assert robot.x == pytest.approx(x, abs=1e-9)
    assert robot.y == pytest.approx(y, abs=1e-9)
    assert robot.tread == pytest.approx(tread, rel=1e-9)


def test_rep103_signs_of_a_left_turn_with_outward_track_slip():
    # Belts 0.2 / 0.4 m/s (left / right), body turns CCW at 1 rad/s with the centre at 0.3 m/s and
    # sliding 0.02 m/s to the right: O' is 0.02 m ahead, 0 m left, T' = 0.2 m.
    robot = virtual_robot(v_ox=0.3, v_oy=-0.02, omega=1.0, v_r=0.4, v_l=0.2)
    assert robot.x == pytest.approx(0.02)
    assert robot.y == pytest.approx(0.0)
    assert robot.tread == pytest.approx(0.2)


def test_belt_speeds_order_is_right_then_left():
    v_r, v_l = belt_speeds(0.3, 1.0, 0.25)  # CCW turn: right belt faster
    assert (v_r, v_l) == pytest.approx((0.425, 0.175))
    assert robot_speeds(v_r, v_l, 0.25) == pytest.approx((0.3, 1.0))


def test_small_yaw_rate_is_unobservable_not_infinite():
    for omega in (0.0, 1e-4, -9e-4):
        with pytest.raises(UnobservableError, match="unobservable"):
            virtual_robot(0.3, 0.01, omega, 0.3, 0.3)
    assert virtual_robot(0.3, 0.0, 1e-3, 0.3, 0.3, omega_min=1e-3).y == pytest.approx(0.0)
    with pytest.raises(VtrackError, match="omega_min"):
        virtual_robot(0.3, 0.0, 1.0, 0.3, 0.3, omega_min=0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_refused(bad):
    with pytest.raises(NonFiniteError, match="v_oy"):
        virtual_robot(0.3, bad, 1.0, 0.4, 0.2)
    with pytest.raises(NonFiniteError, match="tread"):
        belt_speeds(0.3, 1.0, bad)
    with pytest.raises(NonFiniteError, match="v_l"):
        robot_speeds(0.3, bad, 0.25)
    with pytest.raises(NonFiniteError, match="limit"):
        saturate_belts(0.3, 0.2, bad)
    with pytest.raises(NonFiniteError, match="tread"):
        VirtualRobot(0.0, 0.0, bad)
    with pytest.raises(NonFiniteError, match="omega"):
        Motion(t=0.0, v_ox=0.3, v_oy=0.0, omega=bad, v_l=0.3, v_r=0.3)


def test_zero_tread_cannot_give_a_yaw_rate():
    with pytest.raises(VtrackError, match="tread"):
        robot_speeds(0.4, 0.2, 0.0)


@given(v_r=speeds, v_l=speeds, limit=st.floats(min_value=0.1, max_value=1.5))
def test_saturation_keeps_curvature_and_respects_the_limit(v_r, v_l, limit):
    s_r, s_l, saturated = saturate_belts(v_r, v_l, limit)
    assert max(abs(s_r), abs(s_l)) <= limit * (1 + 1e-12)
    assert saturated == (max(abs(v_r), abs(v_l)) > limit)
    if not saturated:
        assert (s_r, s_l) == (v_r, v_l)
    # Same ratio (cross product zero) and same direction: curvature w/V = 2 (v_r - v_l) / (T'(v_r + v_l)).
    assert s_r * v_l - s_l * v_r == pytest.approx(0.0, abs=1e-9)
    assert s_r * v_r + s_l * v_l >= 0.0


def test_saturation_refuses_non_positive_limit():
    with pytest.raises(VtrackError, match="limit"):
        saturate_belts(0.3, 0.2, 0.0)


def test_advance_pose_is_the_exact_arc_of_the_virtual_robot() -> None:
    """advance_pose agrees with fine Euler steps of the rigid body whose virtual robot is fixed, and the
    measured virtual robot of that body's motion is the one it was driven as (Eq. 6 inverts Eq. 5)."""
    robot, v_r, v_l, h = VirtualRobot(0.04, -0.02, 0.35), 0.42, 0.18, 0.5
    exact = advance_pose(Pose2D(0.3, -0.2, 0.7), robot, v_r, v_l, h)
    v, w = 0.5 * (v_r + v_l), (v_r - v_l) / robot.tread
    v_ox, v_oy = v + w * robot.y, -w * robot.x  # the centre's body velocity when O' moves at (v, 0)
    measured = virtual_robot(v_ox, v_oy, w, v_r, v_l)
    assert (measured.x, measured.y, measured.tread) == pytest.approx((robot.x, robot.y, robot.tread))
    x, y, theta, n = 0.3, -0.2, 0.7, 20000
    for _ in range(n):
        dx, dy = rotate(theta, v_ox, v_oy)
        x, y, theta = x + dx * h / n, y + dy * h / n, theta + w * h / n
    assert (exact.x, exact.y, exact.theta) == pytest.approx((x, y, theta), abs=1e-4)
