"""Kanayama on the virtual robot (paper Eqs. 15-18), the controllers and the pure-pursuit baseline,
closed-loop on exact rigid-body plants (zero-order hold at 100 Hz, integrated exactly)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vtrack import paths
from vtrack.controllers import ControlOutput, VirtualRobotController
from vtrack.errors import NonFiniteError, VtrackError
from vtrack.geometry import Pose2D, wrap_angle
from vtrack.kanayama import DEFAULT_GAINS, KanayamaGains, kanayama
from vtrack.kinematics import VirtualRobot, advance_pose
from vtrack.pure_pursuit import RegulatedPurePursuit
from vtrack.trajectory import Trajectory
from vtrack.vehicle import DEFAULT_VEHICLE
from vtrack.virtual_trajectory import VirtualTarget, virtual_target

PERIOD = 0.01
ORIGIN = Pose2D(0.0, 0.0, 0.0)
IDEAL = VirtualRobot(0.0, 0.0, DEFAULT_VEHICLE.gauge)
SLIPPING = VirtualRobot(0.04, 0.01, 0.40)  # the plant's true virtual robot


def closed_loop(controller, trajectory: Trajectory, plant: VirtualRobot, model: VirtualRobot,
                pose: Pose2D = ORIGIN, extra: float = 5.0) -> tuple[np.ndarray, ControlOutput]:
    """Run to `finished` (or duration + extra): rows (t, position error, heading error), last output."""
    rows = []
    n = 0
    while True:
        t = n * PERIOD
        out = controller.command(trajectory, t, pose, model)
        rows.append((t, math.hypot(out.error.x, out.error.y), out.error.theta))
        if out.finished or t > trajectory.duration + extra:
            return np.array(rows), out
        pose = advance_pose(pose, plant, out.command.right, out.command.left, PERIOD)
        n += 1


def test_gains_from_damping_reproduce_the_papers_error_dynamics():
    gains = KanayamaGains.from_damping(zeta=0.7, omega_n=1.5, v_nominal=0.3, time_constant_x=0.4)
    assert 1 / gains.kx == pytest.approx(0.4)
    assert gains.ktheta / (2 * math.sqrt(gains.ky)) == pytest.approx(0.7)
    assert 0.3 * math.sqrt(gains.ky) == pytest.approx(1.5)
    with pytest.raises(VtrackError, match="zeta"):
        KanayamaGains.from_damping(zeta=0.0, omega_n=1.5, v_nominal=0.3, time_constant_x=0.4)
    with pytest.raises(VtrackError, match="ky"):
        KanayamaGains(kx=1.0, ky=math.nan, ktheta=1.0)


def test_kanayama_errors_are_in_the_robots_current_frame():
    gains = KanayamaGains(kx=2.0, ky=40.0, ktheta=12.0)
    facing_north = Pose2D(1.0, 1.0, math.pi / 2)
    on_target = VirtualTarget(1.0, 1.0, math.pi / 2, 0.3, 0.1, 0.0)
    assert kanayama(on_target, facing_north, gains) == pytest.approx((0.3, 0.1))
    ahead = VirtualTarget(1.0, 1.1, math.pi / 2, 0.3, 0.1, 0.0)  # 0.1 m further north = ahead of the robot
    assert kanayama(ahead, facing_north, gains) == pytest.approx((0.3 + 2.0 * 0.1, 0.1))
    left = VirtualTarget(0.9, 1.0, math.pi / 2, 0.3, 0.1, 0.0)  # 0.1 m west = to the robot's left
    assert kanayama(left, facing_north, gains) == pytest.approx((0.3, 0.1 + 0.3 * 40.0 * 0.1))
    turned = VirtualTarget(1.0, 1.0, math.pi / 2 + 0.2, 0.3, 0.1, 0.0)
    v, w = kanayama(turned, facing_north, gains)
    assert (v, w) == pytest.approx((0.3 * math.cos(0.2), 0.1 + 0.3 * 12.0 * math.sin(0.2)))
    wrapped = VirtualTarget(1.0, 1.0, math.pi / 2 + 2 * math.pi + 0.2, 0.3, 0.1, 0.0)
    assert kanayama(wrapped, facing_north, gains) == pytest.approx((v, w))
    with pytest.raises(NonFiniteError):
        kanayama(on_target, Pose2D(math.nan, 1.0, 0.0), gains)


def test_default_gains_are_the_documented_design():
    assert DEFAULT_GAINS.kx == pytest.approx(2.0)
    assert 0.3 * math.sqrt(DEFAULT_GAINS.ky) == pytest.approx(2.0)
    assert DEFAULT_GAINS.ktheta / (2 * math.sqrt(DEFAULT_GAINS.ky)) == pytest.approx(1.0)


@pytest.mark.parametrize("trajectory", [paths.line(6.0, 0.3), paths.circle(1.0, 0.3)], ids=["line", "circle"])
def test_kanayama_on_an_ideal_unicycle_converges_from_initial_errors(trajectory):
    """Position error 0.2 m and heading error 0.3 rad die out; Kanayama alone, control at 100 Hz."""
    pose = Pose2D(-0.1, -0.17, -0.3)  # 0.197 m behind-right of the start, turned 0.3 rad away
    errors = []
    for n in range(int(trajectory.duration / PERIOD)):
        t = n * PERIOD
        target = virtual_target(trajectory, t, IDEAL)
        v, w = kanayama(target, pose, DEFAULT_GAINS)
        point = trajectory.sample(t)
        heading_error = abs(wrap_angle(point.theta - pose.theta))
        errors.append((math.hypot(point.x - pose.x, point.y - pose.y), heading_error))
        for _ in range(10):  # fine substeps of a unicycle, Euler at 1 ms
            pose = Pose2D(pose.x + 1e-3 * v * math.cos(pose.theta), pose.y + 1e-3 * v * math.sin(pose.theta),
                          pose.theta + 1e-3 * w)
    errors = np.array(errors)
    assert errors[0, 0] == pytest.approx(0.2, abs=0.01) and errors[0, 1] == pytest.approx(0.3)
    settled = errors[int(6.0 / PERIOD):]
    assert settled[:, 0].max() < 0.005
    assert settled[:, 1].max() < 0.01
    assert errors[-1, 0] < 0.002


@pytest.mark.parametrize("make", [lambda: paths.circle(1.0, 0.3), lambda: paths.figure_eight(3.0, 0.3)],
                         ids=["circle", "figure-eight"])
def test_known_virtual_robot_tracks_the_vehicle_centre_to_millimetres_and_naive_does_not(make):
    trajectory = make()
    exact, _ = closed_loop(VirtualRobotController(), trajectory, SLIPPING, SLIPPING)
    naive, _ = closed_loop(VirtualRobotController(), trajectory, SLIPPING, IDEAL)
    turning = exact[:, 0] > 3.0  # after the start-up transient (the start heading is 0, not alpha)
    assert exact[turning, 1].max() < 0.005
    assert naive[turning, 1].max() > 0.02
    assert np.sqrt(np.mean(naive[turning, 1] ** 2)) > 5 * np.sqrt(np.mean(exact[turning, 1] ** 2))


def test_output_reports_alpha_target_error_and_finished():
    trajectory = paths.circle(1.0, 0.3)
    controller = VirtualRobotController()
    pose = Pose2D(0.0, -0.05, 0.0)  # 5 cm right of the start
    out = controller.command(trajectory, 0.0, pose, SLIPPING)
    assert out.error.x == pytest.approx(0.0) and out.error.y == pytest.approx(0.05)
    assert out.alpha == pytest.approx(math.asin(0.04 * 1.0))  # sin(alpha) = x_o' w / V = x_o' / R
    assert out.target == virtual_target(trajectory, 0.0, SLIPPING)
    assert not out.finished and not out.alpha_clipped
    end = trajectory.end
    done = controller.command(trajectory, trajectory.duration, Pose2D(end.x, end.y, end.theta), SLIPPING)
    assert done.finished
    late_but_far = controller.command(trajectory, trajectory.duration + 1, Pose2D(0.5, 0.5, 0.0), SLIPPING)
    assert not late_but_far.finished
    _, last = closed_loop(VirtualRobotController(), trajectory, SLIPPING, SLIPPING)
    assert last.finished


def test_belts_saturate_keeping_curvature():
    controller = VirtualRobotController()
    trajectory = paths.line(3.0, 0.3)
    out = controller.command(trajectory, 3.0, Pose2D(0.0, -0.5, 0.0), IDEAL)  # far behind and right
    command = out.command
    assert command.saturated
    assert max(abs(command.left), abs(command.right)) == pytest.approx(DEFAULT_VEHICLE.max_belt_speed)
    # Same curvature as the law asked: w / V = (v_r - v_l) / (T' (v_r + v_l) / 2).
    curvature = (command.right - command.left) / (IDEAL.tread * 0.5 * (command.right + command.left))
    assert curvature == pytest.approx(command.omega_ref / command.v_ref)


def test_belt_acceleration_limit():
    controller = VirtualRobotController(max_belt_accel=2.0)
    trajectory = paths.line(3.0, 0.3)
    first = controller.command(trajectory, 3.0, Pose2D(*_pose_at(trajectory, 3.0)), IDEAL).command
    assert not first.saturated
    second = controller.command(trajectory, 3.01, Pose2D(0.0, -0.5, 0.0), IDEAL).command
    assert second.saturated
    steps = (second.left - first.left, second.right - first.right)
    assert max(map(abs, steps)) == pytest.approx(2.0 * 0.01)
    controller.reset()
    again = controller.command(trajectory, 3.02, Pose2D(0.0, -0.5, 0.0), IDEAL).command
    assert abs(again.right - second.right) > 0.1  # no limit right after reset


def test_infeasible_alpha_is_clipped_and_reported_not_raised():
    trajectory = paths.circle(0.1, 0.1)  # radius 0.1 m
    controller = VirtualRobotController(x_o_bound=0.2)
    out = controller.command(trajectory, 2.0, Pose2D(0.0, 0.0, 0.0), VirtualRobot(0.12, 0.0, 0.3))
    assert out.alpha_clipped
    assert abs(out.alpha) == pytest.approx(math.asin(0.99))
    assert all(math.isfinite(v) for v in (out.command.left, out.command.right))


def test_x_o_bound_clips_the_virtual_centre():
    trajectory = paths.circle(1.0, 0.3)
    controller = VirtualRobotController(x_o_bound=0.1)
    out = controller.command(trajectory, 5.0, Pose2D(0.0, 0.0, 0.0), VirtualRobot(0.5, 0.0, 0.3))
    assert out.alpha == pytest.approx(math.asin(0.1))
    assert VirtualRobotController().x_o_bound == pytest.approx(DEFAULT_VEHICLE.track_length / 2)


def test_bad_input_raises_typed_errors():
    trajectory = paths.line(1.0, 0.3)
    controller = VirtualRobotController()
    with pytest.raises(NonFiniteError):
        controller.command(trajectory, math.nan, Pose2D(0.0, 0.0, 0.0), IDEAL)
    with pytest.raises(NonFiniteError):
        controller.command(trajectory, 0.0, Pose2D(0.0, math.inf, 0.0), IDEAL)
    with pytest.raises(VtrackError, match="tread must be > 0"):
        controller.command(trajectory, 0.0, Pose2D(0.0, 0.0, 0.0), VirtualRobot(0.0, 0.0, -0.3))
    with pytest.raises(VtrackError, match="x_o_bound"):
        VirtualRobotController(x_o_bound=-1.0)
    with pytest.raises(NonFiniteError):
        RegulatedPurePursuit().command(trajectory, 0.0, Pose2D(math.nan, 0.0, 0.0), IDEAL)
    with pytest.raises(VtrackError, match="min_lookahead"):
        RegulatedPurePursuit(min_lookahead=1.0, max_lookahead=0.5)


def test_pure_pursuit_follows_the_path_on_an_ideal_drive():
    for trajectory in (paths.line(3.0, 0.3), paths.circle(1.0, 0.3)):
        rows, last = closed_loop(RegulatedPurePursuit(), trajectory, IDEAL, SLIPPING)  # robot is ignored
        assert last.finished and last.target is None and last.alpha == 0.0
        assert rows[-1, 0] < trajectory.duration + 1.0
        assert np.sqrt(np.mean(rows[:, 1] ** 2)) < 0.02


def test_pure_pursuit_converges_from_an_offset_and_keeps_its_progress_on_a_figure_eight():
    trajectory = paths.figure_eight(3.0, 0.3)
    controller = RegulatedPurePursuit()
    rows, last = closed_loop(controller, trajectory, IDEAL, IDEAL, pose=Pose2D(0.0, -0.15, 0.0))
    assert last.finished  # it went round both lobes in order despite the crossing
    assert controller.progress == pytest.approx(np.hypot(*np.diff([trajectory.arrays()["x"],
                                                                   trajectory.arrays()["y"]])).sum(), abs=0.1)
    late = rows[rows[:, 0] > 8.0]
    assert late[:, 1].max() < 0.05


def test_pure_pursuit_regulates_speed_on_tight_arcs():
    controller = RegulatedPurePursuit(regulated_min_radius=0.5)
    trajectory = paths.circle(0.25, 0.3)
    out = controller.command(trajectory, 2.0, Pose2D(*_pose_at(trajectory, 2.0)), IDEAL)
    assert out.command.v_ref < 0.3 * 0.25 / 0.5 * 1.3
    assert out.command.v_ref >= 0.05


def _pose_at(trajectory: Trajectory, t: float) -> tuple[float, float, float]:
    point = trajectory.sample(t)
    return point.x, point.y, point.theta


def test_pure_pursuit_keeps_time_on_a_timed_trajectory():
    # A 0.25 m circle is inside the 0.3 m regulation radius: regulation slows it to ~0.25 m/s, and the
    # speed profile alone leaves it ever further behind the clock; the along-track feedback catches up.
    trajectory = paths.circle(0.25, 0.3)
    rows, last = closed_loop(RegulatedPurePursuit(), trajectory, IDEAL, IDEAL)
    assert last.finished and rows[-1, 0] < trajectory.duration + 0.1
    timed_rms = np.sqrt(np.mean(rows[:, 1] ** 2))
    assert timed_rms < 0.035
    untimed = RegulatedPurePursuit(max_along_speed=1e-9)  # the speed profile alone, no timekeeping
    rows_untimed, _ = closed_loop(untimed, trajectory, IDEAL, IDEAL)
    assert np.sqrt(np.mean(rows_untimed[:, 1] ** 2)) > 5.0 * timed_rms


def test_pure_pursuit_progress_never_falls_behind_the_clock_and_its_feedback_is_bounded():
    trajectory = paths.line(3.0, 0.3)
    controller = RegulatedPurePursuit(max_along_speed=0.1)
    out = controller.command(trajectory, 5.0, ORIGIN, IDEAL)  # 1.3 m behind the clock's point
    clock = trajectory.sample(5.0)
    assert controller.progress == pytest.approx(clock.x, abs=0.01)
    assert out.command.v_ref == pytest.approx(clock.v + 0.1)
    ahead = trajectory.sample(6.0)
    out = controller.command(trajectory, 5.0, Pose2D(ahead.x, 0.0, 0.0), IDEAL)  # 0.3 m ahead
    assert out.command.v_ref == pytest.approx(clock.v - 0.1)
    with pytest.raises(VtrackError, match="along_gain"):
        RegulatedPurePursuit(along_gain=0.0)
