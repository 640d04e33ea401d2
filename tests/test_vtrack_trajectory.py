"""Trajectories (paper Section 3.1, Eqs. 8-10), feasibility of Eq. 11 and the virtual target (Eqs. 11-14)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtrack.errors import InfeasibleError, NonFiniteError, TrajectoryError, VtrackError
from vtrack.geometry import Pose2D, rotate, wrap_angle
from vtrack.kinematics import VirtualRobot
from vtrack.trajectory import Trajectory, TrajectoryLimits, TrajectoryPoint, check_feasible
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams
from vtrack.virtual_trajectory import altered_heading, target_values, virtual_target

RADIUS, SPEED = 1.0, 0.3


def circle_columns(n: int = 401, dt: float = 0.05, radius: float = RADIUS, speed: float = SPEED) -> dict:
    """Analytic CCW circle through the origin, heading 0 at t = 0 (exactly consistent with Eqs. 8-10)."""
    t = np.arange(n) * dt
    phase = speed * t / radius
    return {"t": t, "x": radius * np.sin(phase), "y": radius * (1 - np.cos(phase)), "theta": phase,
            "v": np.full(n, speed), "omega": np.full(n, speed / radius)}


def circle(**kwargs) -> Trajectory:
    return Trajectory.from_samples(**circle_columns(**kwargs))


def with_column(name: str, index: int, value: float, **kwargs) -> dict:
    columns = {key: np.array(values, dtype=float) for key, values in circle_columns(**kwargs).items()}
    columns[name][index] = value
    return columns


def test_sample_interpolates_linearly_and_clamps_at_the_ends():
    trajectory = circle()
    assert len(trajectory) == 401
    assert trajectory.duration == pytest.approx(20.0)
    point = trajectory.sample(1.025)  # halfway between samples 20 and 21
    a = trajectory.arrays()
    assert point.x == pytest.approx(0.5 * (a["x"][20] + a["x"][21]))
    assert point.theta == pytest.approx(0.5 * (a["theta"][20] + a["theta"][21]))
    assert point.v == pytest.approx(SPEED)
    assert trajectory.sample(-1.0) == trajectory.start == trajectory.sample(0.0)
    end = trajectory.sample(99.0)
    assert (end.t, end.x, end.y) == (trajectory.end.t, trajectory.end.x, trajectory.end.y)
    assert end.theta == pytest.approx(wrap_angle(trajectory.end.theta))
    with pytest.raises(NonFiniteError):
        trajectory.sample(math.nan)


def test_heading_is_interpolated_on_the_circle():
    # Half a lap of radius 1 m: heading reaches pi; given wrapped, the step from +3.1 to -3.1 is short.
    columns = circle_columns(n=300, dt=0.04, speed=math.pi / 10)
    columns["theta"] = (columns["theta"] + math.pi) % (2 * math.pi) - math.pi
    trajectory = Trajectory.from_samples(**columns)  # wrapped headings are consistent too
    i = int(np.flatnonzero(np.diff(columns["theta"]) < -math.pi)[0])
    mid = trajectory.sample(0.5 * (columns["t"][i] + columns["t"][i + 1]))
    assert abs(wrap_angle(mid.theta - math.pi)) < 0.02


@settings(max_examples=50, deadline=None)
@given(t=st.floats(min_value=0.0, max_value=20.0))
def test_sample_is_close_to_the_analytic_circle(t):
    point = circle(dt=0.05).sample(t)
    phase = SPEED * t / RADIUS
    # Linear interpolation of a circle sampled every 15 mm: chord error below R (dphi)^2 / 8 ~ 0.03 mm.
    assert point.x == pytest.approx(math.sin(phase), abs=1e-4)
    assert point.y == pytest.approx(1 - math.cos(phase), abs=1e-4)
    assert abs(wrap_angle(point.theta - phase)) < 1e-9


def test_arrays_are_read_only_copies_of_the_samples():
    trajectory = circle()
    arrays = trajectory.arrays()
    assert set(arrays) == {"t", "x", "y", "theta", "v", "omega"}
    with pytest.raises(ValueError):
        arrays["x"][0] = 1.0


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ({name: [] for name in ("t", "x", "y", "theta", "v", "omega")}, "at least 2 samples"),
        ({name: [0.0] if name != "v" else [0.3] for name in ("t", "x", "y", "theta", "v", "omega")},
         "at least 2 samples"),
        (with_column("x", 3, math.nan), r"sample 3: x = nan m is not finite"),
        (with_column("omega", 7, math.inf), r"sample 7: omega = inf rad/s is not finite"),
        (with_column("t", 0, 0.1), r"sample 0: t = 0.1 s must be 0"),
        (with_column("t", 5, 0.2), r"sample 5: t = 0.2 s must be greater than the previous sample's 0.2"),
        (with_column("v", 9, 0.0), r"sample 9: v = 0.0 m/s must be > 0"),
        (with_column("v", 2, -0.3), r"sample 2: v = -0.3 m/s must be > 0"),
        (with_column("x", 100, 0.5), r"sample 100: x = 0.5 m is inconsistent .* Eq. 8"),
        (with_column("theta", 50, 2.0), r"sample 50: theta = 2.0 rad is inconsistent .* Eq. 10"),
    ],
)
def test_bad_samples_are_refused_naming_field_index_and_value(columns, message):
    with pytest.raises(TrajectoryError, match=message):
        Trajectory.from_samples(**columns)


def test_unequal_lengths_and_non_numbers_are_refused():
    columns = circle_columns()
    columns["y"] = columns["y"][:-1]
    with pytest.raises(TrajectoryError, match="equal lengths: t has 401 samples, y has 400"):
        Trajectory.from_samples(**columns)
    columns = circle_columns()
    columns["v"] = ["fast"] * 401
    with pytest.raises(TrajectoryError, match="column v must hold numbers"):
        Trajectory.from_samples(**columns)
    columns["v"] = 0.3
    with pytest.raises(TrajectoryError, match="column v must be a sequence"):
        Trajectory.from_samples(**columns)


def test_limits_are_enforced_with_the_first_offending_sample():
    limits = TrajectoryLimits(max_speed=0.5, max_yaw_rate=0.4, max_lateral_accel=0.1)
    Trajectory.from_samples(**circle_columns(), limits=limits)
    with pytest.raises(TrajectoryError, match=r"sample 0: v = 0.6 m/s exceeds the speed limit 0.5"):
        Trajectory.from_samples(**circle_columns(speed=0.6, radius=2.0), limits=limits)
    with pytest.raises(TrajectoryError, match=r"sample 0: omega = 0.6 rad/s exceeds the yaw-rate limit 0.4"):
        Trajectory.from_samples(**circle_columns(speed=0.3, radius=0.5), limits=limits)
    with pytest.raises(TrajectoryError, match=r"sample 0: lateral acceleration v\*omega = 0.125 m/s\^2"):
        Trajectory.from_samples(**circle_columns(speed=0.5, radius=2.0), limits=limits)
    small = TrajectoryLimits(max_speed=1.0, max_yaw_rate=1.0, max_lateral_accel=1.0, max_samples=400)
    with pytest.raises(TrajectoryError, match="401 samples, more than the limit 400"):
        Trajectory.from_samples(**circle_columns(), limits=small)


def test_consistency_tolerance_is_configurable():
    columns = with_column("y", 100, circle_columns()["y"][100] + 0.03)
    Trajectory.from_samples(**columns)  # 3 cm is within the default 5 cm
    strict = TrajectoryLimits(max_speed=1.0, max_yaw_rate=1.0, max_lateral_accel=1.0, consistency_tol=0.01)
    with pytest.raises(TrajectoryError, match=r"sample 100: y = .* Eq. 9, .*\(tolerance 0.01 m\)"):
        Trajectory.from_samples(**columns, limits=strict)


def test_a_speed_that_does_not_match_the_positions_is_inconsistent():
    columns = circle_columns()
    columns["v"] = columns["v"] * 1.05  # 5 % too fast: 30 cm off after 6 m
    with pytest.raises(TrajectoryError, match="inconsistent with the speeds"):
        Trajectory.from_samples(**columns)


def test_limits_from_vehicle():
    limits = TrajectoryLimits.from_vehicle(VehicleParams(gauge=0.5, max_belt_speed=2.0))
    assert limits.max_speed == 2.0
    assert limits.max_yaw_rate == pytest.approx(8.0)
    assert limits.max_lateral_accel == pytest.approx(0.25 * 9.80665)
    assert limits.max_samples == 100_000
    # A quarter of the belts' 2 m/s^2 spent on T'_max / 2 = 0.7 gauges: the other belt moves the opposite way.
    assert limits.max_yaw_accel == pytest.approx(0.25 * 2.0 / (0.7 * 0.5))
    with pytest.raises(TrajectoryError, match="max_yaw_rate"):
        TrajectoryLimits(max_speed=1.0, max_yaw_rate=-1.0, max_lateral_accel=1.0)
    with pytest.raises(TrajectoryError, match="max_yaw_accel"):
        TrajectoryLimits(max_speed=1.0, max_yaw_rate=1.0, max_lateral_accel=1.0, max_yaw_accel=math.nan)
    assert TrajectoryLimits(max_speed=1.0, max_yaw_rate=1.0, max_lateral_accel=1.0).max_yaw_accel is None


def test_transformed_expresses_a_vehicle_frame_trajectory_in_the_world():
    trajectory = circle()
    pose = Pose2D(1.0, 2.0, math.pi / 2)
    world = trajectory.transformed(pose)
    for t in (0.0, 3.3, 20.0):
        local, moved = trajectory.sample(t), world.sample(t)
        expected = pose.compose(Pose2D(local.x, local.y, local.theta))
        assert (moved.x, moved.y) == pytest.approx((expected.x, expected.y))
        assert wrap_angle(moved.theta - expected.theta) == pytest.approx(0.0, abs=1e-12)
        assert (moved.v, moved.omega) == (local.v, local.omega)
    assert world.start == TrajectoryPoint(0.0, 1.0, 2.0, math.pi / 2, SPEED, SPEED / RADIUS)
    with pytest.raises(NonFiniteError):
        trajectory.transformed(Pose2D(math.nan, 0.0, 0.0))


def test_check_feasible_names_the_first_infeasible_sample():
    trajectory = circle(radius=0.1, speed=0.1)  # infeasible from sample 0 for |x_o'| up to 0.1 m
    check_feasible(trajectory, 0.099)
    with pytest.raises(InfeasibleError, match=r"sample 0 .* radius of 0.1 m, not wider than the bound 0.1 m"):
        check_feasible(trajectory, 0.1)
    with pytest.raises(InfeasibleError, match="x_o_bound"):
        check_feasible(trajectory, math.nan)


def test_altered_heading_of_eq_11():
    assert altered_heading(0.04, 0.3, 0.3) == pytest.approx(math.asin(0.04))
    assert altered_heading(-0.04, 0.3, 0.3) == pytest.approx(-math.asin(0.04))
    assert altered_heading(0.04, 0.0, 0.3) == 0.0
    with pytest.raises(InfeasibleError, match="no solution"):
        altered_heading(0.2, 2.0, 0.4)
    with pytest.raises(InfeasibleError):
        altered_heading(0.0, 0.0, 0.0)  # V = 0 (the paper assumes V > 0)
    with pytest.raises(InfeasibleError):
        altered_heading(0.0, 0.1, -0.3)
    with pytest.raises(NonFiniteError):
        altered_heading(0.04, math.nan, 0.3)


def test_virtual_target_of_the_ideal_robot_is_the_trajectory():
    trajectory = circle()
    target = virtual_target(trajectory, 4.2, VirtualRobot(0.0, 0.0, 0.25))
    point = trajectory.sample(4.2)
    assert (target.x, target.y, target.theta) == pytest.approx((point.x, point.y, point.theta))
    assert target.v == pytest.approx(point.v)
    assert target.omega == pytest.approx(point.omega)
    assert target.alpha == 0.0


def test_virtual_target_on_a_circle_moves_as_a_rigid_body_point():
    """Eqs. 12-14: the virtual target moves at V_o'd along theta_o'd and turns at w_o'd."""
    trajectory = circle(dt=0.01, n=2001)
    robot = VirtualRobot(0.04, 0.01, 0.40)
    h = 1e-3
    before, target, after = (virtual_target(trajectory, t, robot) for t in (5.0 - h, 5.0, 5.0 + h))
    alpha = math.asin(0.04 * (SPEED / RADIUS) / SPEED)
    assert target.alpha == pytest.approx(alpha)
    point = trajectory.sample(5.0)
    dx, dy = rotate(point.theta + alpha, 0.04, 0.01)
    assert (target.x, target.y) == pytest.approx((point.x + dx, point.y + dy))
    assert target.theta == pytest.approx(wrap_angle(point.theta + alpha))
    assert target.v == pytest.approx(SPEED * math.cos(alpha) - (SPEED / RADIUS) * 0.01)
    vx, vy = (after.x - before.x) / (2 * h), (after.y - before.y) / (2 * h)
    assert (vx, vy) == pytest.approx((target.v * math.cos(target.theta), target.v * math.sin(target.theta)),
                                     abs=1e-5)
    assert wrap_angle(after.theta - before.theta) / (2 * h) == pytest.approx(target.omega, abs=1e-5)


def test_virtual_target_turn_rate_includes_the_change_of_alpha():
    # A speed ramp on a circle changes x_o' w / V: w_o'd = w_od + d(alpha)/dt.
    t = np.arange(1001) * 0.01
    v = 0.1 + 0.02 * t
    s = 0.1 * t + 0.01 * t**2
    columns = {"t": t, "x": np.sin(s), "y": 1 - np.cos(s), "theta": s, "v": v, "omega": v}
    trajectory = Trajectory.from_samples(**columns)
    robot = VirtualRobot(0.05, 0.0, 0.3)
    target = virtual_target(trajectory, 5.0, robot)
    # alpha = asin(x_o' omega / v) = asin(0.05) is constant here: omega / v = 1 / R.
    assert target.omega == pytest.approx(0.2, rel=1e-6)
    columns["omega"] = v * (1 + 0.1 * t)  # curvature growing: alpha grows
    columns["theta"] = np.concatenate(([0.0], np.cumsum(0.5 * (columns["omega"][1:] + columns["omega"][:-1])
                                                        * 0.01)))
    heading = columns["theta"]
    columns["x"] = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] * np.cos(heading[1:]) + v[:-1]
                                                           * np.cos(heading[:-1])) * 0.01)))
    columns["y"] = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] * np.sin(heading[1:]) + v[:-1]
                                                           * np.sin(heading[:-1])) * 0.01)))
    trajectory = Trajectory.from_samples(**columns)
    h = 1e-3
    alpha = [math.asin(0.05 * (1 + 0.1 * tt)) for tt in (5.0 - h, 5.0 + h)]
    target = virtual_target(trajectory, 5.0, robot)
    assert target.omega == pytest.approx(trajectory.sample(5.0).omega + (alpha[1] - alpha[0]) / (2 * h),
                                         rel=1e-4)


def test_virtual_target_refuses_infeasible_alpha_but_the_loop_variant_clips():
    trajectory = circle(radius=0.1, speed=0.1)
    with pytest.raises(InfeasibleError):
        virtual_target(trajectory, 1.0, VirtualRobot(0.12, 0.0, 0.3))
    target, _, clipped = target_values(trajectory, 1.0, 0.12, 0.0, 0.01, max_sin=0.99)
    assert clipped
    assert target[5] == pytest.approx(math.asin(0.99))
    assert all(math.isfinite(value) for value in target)
    with pytest.raises(VtrackError, match="dt_alpha"):
        virtual_target(trajectory, 1.0, VirtualRobot(0.0, 0.0, 0.3), dt_alpha=0.0)


def test_default_vehicle_limits_accept_the_benchmark_speeds():
    limits = TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE)
    Trajectory.from_samples(**circle_columns(), limits=limits)
