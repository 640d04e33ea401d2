"""Trajectory generators: geometry, speed profile (V > 0, ramps, limits) and validity (Eqs. 8-10)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtrack import paths
from vtrack.errors import InfeasibleError, TrajectoryError
from vtrack.geometry import Pose2D, wrap_angle
from vtrack.trajectory import Trajectory, TrajectoryLimits, check_feasible
from vtrack.vehicle import DEFAULT_VEHICLE

LIMITS = TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE)


def check_profile(trajectory: Trajectory, speed: float, accel: float = paths.DEFAULT_ACCEL) -> dict:
    """Facts every generated trajectory shares; returns its arrays."""
    a = trajectory.arrays()
    assert a["t"][0] == 0.0
    assert np.all(a["v"] > 0.0)
    assert a["v"][0] == pytest.approx(paths.DEFAULT_V_MIN)
    assert a["v"][-1] == pytest.approx(paths.DEFAULT_V_MIN, abs=1e-3)
    assert a["v"].max() <= speed * (1 + 1e-9)
    assert np.all(np.diff(a["t"]) <= 0.01 + 1e-12)
    assert np.abs(np.diff(a["v"]) / np.diff(a["t"])).max() <= accel * 1.05
    return a


def test_line():
    trajectory = paths.line(3.0, 0.3, limits=LIMITS)
    a = check_profile(trajectory, 0.3)
    assert a["v"].max() == pytest.approx(0.3)
    assert (a["x"][-1], a["y"][-1]) == pytest.approx((3.0, 0.0))
    assert np.all(a["omega"] == 0.0) and np.all(a["theta"] == 0.0)
    # Ramp from 0.02 to 0.3 m/s at 0.5 m/s^2 takes 0.56 s each way; the rest is cruise.
    cruise = 3.0 - 2 * (0.3**2 - 0.02**2) / (2 * paths.DEFAULT_ACCEL)
    assert trajectory.duration == pytest.approx(cruise / 0.3 + 2 * 0.28 / paths.DEFAULT_ACCEL, rel=1e-3)


@pytest.mark.parametrize("ccw", [True, False])
def test_circle(ccw):
    trajectory = paths.circle(1.0, 0.3, ccw=ccw, limits=LIMITS)
    a = check_profile(trajectory, 0.3)
    centre_y = 1.0 if ccw else -1.0
    assert np.hypot(a["x"], a["y"] - centre_y) == pytest.approx(np.ones(len(trajectory)), abs=1e-6)
    assert (a["x"][-1], a["y"][-1]) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert a["theta"][-1] == pytest.approx(2 * math.pi * centre_y)
    assert a["omega"] == pytest.approx(a["v"] * centre_y)


def test_figure_eight_switches_turning_direction_and_closes():
    trajectory = paths.figure_eight(3.0, 0.3, limits=LIMITS)
    a = check_profile(trajectory, 0.3)
    assert (a["x"][-1], a["y"][-1]) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert wrap_angle(a["theta"][-1]) == pytest.approx(0.0, abs=1e-6)
    assert a["theta"][0] == 0.0
    # Lemniscate of Bernoulli: curvature up to 3 / a = 6 / size at the tips, both signs.
    curvature = a["omega"] / a["v"]
    assert curvature.max() == pytest.approx(2.0, rel=1e-3)
    assert curvature.min() == pytest.approx(-2.0, rel=1e-3)
    lobe = np.sign(curvature[np.abs(curvature) > 0.5])
    assert np.count_nonzero(np.diff(lobe)) == 1  # one switch between the lobes
    # Tips 1.5 m from the crossing; the lobes lie at 45 deg to the start heading.
    assert np.hypot(a["x"], a["y"]).max() == pytest.approx(1.5, rel=1e-4)


def test_s_curve():
    trajectory = paths.s_curve(6.0, 1.0, 0.3, limits=LIMITS)
    a = check_profile(trajectory, 0.3)
    assert (a["x"][-1], a["y"][-1], a["theta"][-1]) == pytest.approx((6.0, 1.0, 0.0), abs=1e-9)
    assert a["omega"][0] == pytest.approx(0.0, abs=1e-9)
    left, right = a["omega"] > 1e-3, a["omega"] < -1e-3
    assert np.flatnonzero(left).max() < np.flatnonzero(right).min()  # left bend first, then right


def test_a_start_pose_moves_the_trajectory():
    pose = Pose2D(2.0, -1.0, 0.7)
    moved = paths.circle(0.5, 0.2, start=pose)
    local = paths.circle(0.5, 0.2)
    assert moved.start.x == 2.0 and moved.start.y == -1.0 and moved.start.theta == pytest.approx(0.7)
    assert moved.sample(3.0).x == pytest.approx(local.transformed(pose).sample(3.0).x)


SQUARE = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]]


def test_waypoints_round_the_corners_within_the_limits():
    limits = TrajectoryLimits(max_speed=1.0, max_yaw_rate=2.0, max_lateral_accel=0.4)
    trajectory = paths.through_waypoints(SQUARE, 0.4, limits)
    a = check_profile(trajectory, 0.4)
    assert (a["x"][0], a["y"][0]) == (0.0, 0.0)
    assert (a["x"][-1], a["y"][-1]) == pytest.approx((0.0, 0.0), abs=1e-5)
    assert a["theta"][-1] == pytest.approx(1.5 * math.pi)
    assert np.abs(a["v"] * a["omega"]).max() <= 0.4 * (1 + 1e-6)
    assert np.abs(a["omega"]).max() <= 2.0
    # Full speed fits the corners: radius 0.4^2 / 0.4 = 0.4 m, which the 2 m legs allow.
    assert a["v"].max() == pytest.approx(0.4)
    assert np.abs(a["omega"] / a["v"]).max() == pytest.approx(1 / 0.4, rel=1e-3)
    # Each corner is cut by about R (sqrt 2 - 1) = 0.166 m at its apex (the clothoids add ~1.5 mm).
    corner = np.hypot(a["x"] - 2.0, a["y"] - 2.0).min()
    assert corner == pytest.approx(0.4 * (math.sqrt(2) - 1), abs=3e-3)


def test_waypoints_slow_down_where_the_legs_are_short():
    limits = TrajectoryLimits(max_speed=1.0, max_yaw_rate=8.0, max_lateral_accel=0.4)
    zigzag = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.3], [2.0, 0.3]]
    trajectory = paths.through_waypoints(zigzag, 0.4, limits)
    a = check_profile(trajectory, 0.4)
    assert (a["x"][-1], a["y"][-1], a["theta"][-1]) == pytest.approx((2.0, 0.3, 0.0), abs=1e-5)
    # 0.4 m/s wants a 0.4 m radius; half of the 0.3 m leg per corner allows less, so the corners slow down.
    curvature = np.abs(a["omega"] / a["v"])
    peak = int(np.argmax(curvature))
    assert curvature[peak] > 1 / 0.15
    assert a["v"][peak] == pytest.approx(math.sqrt(0.4 / curvature[peak]), rel=0.02)
    assert np.abs(a["v"] * a["omega"]).max() <= 0.4 * (1 + 1e-6)


def test_waypoints_respect_min_radius_so_alpha_stays_feasible():
    limits = TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE)
    # Without the yaw-acceleration bound the short default clothoids reach the tight arc's curvature.
    tight = paths.through_waypoints(SQUARE, 0.4, dataclasses.replace(limits, max_yaw_accel=None))
    with pytest.raises(InfeasibleError, match=r"Eq\. 11"):
        check_feasible(tight, 0.15)  # radius 0.065 m < 0.15 m
    safe = paths.through_waypoints(SQUARE, 0.4, limits, min_radius=0.19)
    check_feasible(safe, 0.15)
    a = safe.arrays()
    assert np.abs(a["omega"] / a["v"]).max() <= 1 / 0.19 * (1 + 1e-6)


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([[0.0, 0.0]], "at least 2 waypoints"),
        ([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]], "waypoint 2 repeats the previous one"),
        ([[0.0, 0.0], [1.0, math.nan]], "waypoint 1 .* not finite"),
        ([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], "waypoint 1 turns back by 180.0 deg"),
        ([[0.0, 0.0], [1.0, 0.0], [1.0, 0.01], [2.0, 0.01]], "waypoint 1: the legs around it are too short"),
        ([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], r"\[x, y\] pairs"),
        ([["a", "b"], [1.0, 0.0]], r"\[x, y\] pairs of numbers"),
    ],
)
def test_bad_waypoints_are_refused(points, message):
    with pytest.raises(TrajectoryError, match=message):
        paths.through_waypoints(points, 0.3, LIMITS, min_radius=0.1)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: paths.line(-1.0, 0.3), "length must be finite and > 0"),
        (lambda: paths.line(1.0, 0.01), r"v_min = 0.02 m/s must not exceed the path speed 0.01"),
        (lambda: paths.circle(math.inf, 0.3), "radius"),
        (lambda: paths.line(1.0, 0.3, dt=0.0), "dt"),
        (lambda: paths.s_curve(2.0, math.nan, 0.3), "amplitude"),
        (lambda: paths.circle(0.2, 0.9, limits=LIMITS), "lateral acceleration"),
    ],
)
def test_bad_parameters_are_refused(make, message):
    with pytest.raises(TrajectoryError, match=message):
        make()


@settings(max_examples=15, deadline=None)
@given(radius=st.floats(min_value=0.3, max_value=3.0), speed=st.floats(min_value=0.1, max_value=1.0),
       laps=st.floats(min_value=0.1, max_value=2.0), size=st.floats(min_value=1.0, max_value=6.0))
def test_generated_trajectories_pass_a_strict_consistency_check(radius, speed, laps, size):
    strict = TrajectoryLimits(max_speed=1.0, max_yaw_rate=100.0, max_lateral_accel=100.0,
                              consistency_tol=1e-3)
    for trajectory in (paths.circle(radius, speed, laps), paths.figure_eight(size, speed)):
        a = trajectory.arrays()
        Trajectory.from_samples(**a, limits=strict)  # re-validate, 1 mm / 1 mrad


def test_waypoint_corners_keep_the_yaw_acceleration_the_belts_can_follow():
    limits = TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE)
    assert limits.max_yaw_accel is not None
    square = [[0.0, 0.0], [1.5, 0.0], [1.5, 1.5], [0.0, 1.5], [0.0, 0.0]]
    a = check_profile(paths.through_waypoints(square, 0.4, limits, min_radius=0.2), 0.4)
    yaw_accel = np.abs(np.diff(a["omega"]) / np.diff(a["t"]))
    assert yaw_accel.max() <= limits.max_yaw_accel * 1.01
    # Same speed and the same tight arcs: the clothoids got longer, the corners did not get wider.
    assert a["v"].max() == pytest.approx(0.4)
    assert np.abs(a["omega"] / a["v"]).max() == pytest.approx(1 / 0.2, rel=1e-3)
    unbounded = paths.through_waypoints(square, 0.4, dataclasses.replace(limits, max_yaw_accel=None),
                                        min_radius=0.2).arrays()
    assert np.abs(np.diff(unbounded["omega"]) / np.diff(unbounded["t"])).max() > 2.0 * limits.max_yaw_accel


def test_waypoint_corners_are_slowed_before_their_clothoids_begin():
    limits = TrajectoryLimits(max_speed=1.0, max_yaw_rate=8.0, max_lateral_accel=0.4, max_yaw_accel=3.0)
    zigzag = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.3], [2.0, 0.3]]
    a = check_profile(paths.through_waypoints(zigzag, 0.4, limits), 0.4)
    turning = np.abs(a["omega"]) > 1e-9
    # The corners' speed is reached on the legs and held through clothoids and arc: the yaw
    # acceleration is then v^2 d(kappa)/ds only, which the clothoid length bounds.
    assert np.ptp(a["v"][turning]) < 1e-3
    assert np.abs(np.diff(a["omega"]) / np.diff(a["t"])).max() <= 3.0 * 1.01
