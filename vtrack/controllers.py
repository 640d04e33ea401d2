"""Trajectory-tracking controllers behind one interface; the paper's virtual-robot law (Eqs. 11-18).

The "naive" baseline is `VirtualRobotController` given VirtualRobot(0, 0, gauge) (an ideal
differential drive: Kanayama on the vehicle centre with the physical gauge); "fixed" gives it a
constant robot identified beforehand; the paper's method feeds it a predicted robot every cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from vtrack.errors import NonFiniteError, VtrackError, require_positive
from vtrack.geometry import Pose2D, rotate, rotate_inverse, wrap_angle
from vtrack.kanayama import DEFAULT_GAINS, KanayamaGains, kanayama_values
from vtrack.kinematics import VirtualRobot, belt_speeds, saturate_belts
from vtrack.trajectory import Trajectory
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams
from vtrack.virtual_trajectory import DEFAULT_DT_ALPHA, MAX_SIN_ALPHA, VirtualTarget, target_values

DEFAULT_END_TOLERANCE = 0.05
"""Distance (m) within which the end of the trajectory counts as reached."""


@dataclass(frozen=True, slots=True)
class BeltCommand:
    """Belt speed references (m/s) and the virtual-robot speeds (V_ref, w_ref) they came from.

    saturated: the belts were scaled down (speed limit, keeping curvature) or rate-limited.
    """

    left: float
    right: float
    saturated: bool
    v_ref: float
    omega_ref: float


@dataclass(frozen=True, slots=True)
class TrackingError:
    """Desired minus actual vehicle centre, in the vehicle frame (m, m), and heading error (rad).

    The heading error is against the trajectory's heading theta_od, not the altered one: a
    controller that crabs by alpha on purpose shows it here (see ControlOutput.alpha).
    """

    x: float
    y: float
    theta: float


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control cycle's result; target is None for controllers without a virtual target."""

    command: BeltCommand
    error: TrackingError
    target: VirtualTarget | None
    alpha: float
    finished: bool
    alpha_clipped: bool = False  # Eq. 11 had no solution for the robot used: sin(alpha) was clipped


class Controller(Protocol):
    """What the vehicle service and the benchmark run every cycle."""

    def command(self, trajectory: Trajectory, t: float, pose: Pose2D, robot: VirtualRobot) -> ControlOutput:
        """Belt references at trajectory time t for the vehicle centre at `pose` (world frame)."""
        ...

    def reset(self) -> None:
        """Forget per-run state; call it before following a new trajectory."""
        ...


def tracking_error(point: tuple[float, ...], pose: Pose2D) -> TrackingError:
    """Error of the vehicle centre against a trajectory sample (t, x, y, theta, v, omega)."""
    ex, ey = rotate_inverse(pose.theta, point[1] - pose.x, point[2] - pose.y)
    return TrackingError(ex, ey, wrap_angle(point[3] - pose.theta))


def end_reached(trajectory: Trajectory, t: float, error: TrackingError, tolerance: float) -> bool:
    """Trajectory time is over and the end point is within tolerance or no longer ahead of the vehicle."""
    if t < trajectory.duration:
        return False
    return math.hypot(error.x, error.y) <= tolerance or (error.x <= 0.0 and abs(error.y) <= tolerance)


def check_pose(t: float, pose: Pose2D) -> None:
    """Refuse a non-finite time or pose before it can reach the belts."""
    if not (math.isfinite(t) and math.isfinite(pose.x) and math.isfinite(pose.y)
            and math.isfinite(pose.theta)):
        raise NonFiniteError(f"controller input must be finite, got t={t!r}, pose={pose!r}")


class VirtualRobotController:
    """The paper's control law (Eqs. 11-18) for a given virtual robot (which may change every cycle).

    Per cycle: alpha (Eq. 11; clipped just below 90 deg and reported if infeasible), the virtual
    target (Eqs. 12-14), the virtual centre p_o' = p_o + R(theta) p_o' (Eq. 16 without its typo),
    Kanayama (Eqs. 15, 17), belts with the robot's tread (Eq. 18), scaled to the belt limit keeping
    curvature, and optionally rate-limited to max_belt_accel (m/s^2, by the time between calls).

    x_o_bound clips the robot's x_o' (default: half the track contact length, where quasi-static
    friction keeps the instantaneous centre of rotation); trajectories checked with
    `check_feasible(trajectory, x_o_bound)` then never need the alpha clip (without drift).

    drift (an extension of Eq. 11, see `altered_heading`): called every cycle for the lateral drift
    v_drift (m/s) to crab against, e.g. a parameter source's `drift`; None is the paper's Eq. 11.
    """

    def __init__(self, gains: KanayamaGains = DEFAULT_GAINS, vehicle: VehicleParams = DEFAULT_VEHICLE, *,
                 x_o_bound: float | None = None, max_belt_accel: float | None = None,
                 end_tolerance: float = DEFAULT_END_TOLERANCE, dt_alpha: float = DEFAULT_DT_ALPHA,
                 drift: Callable[[], float] | None = None) -> None:
        bound = 0.5 * vehicle.track_length if x_o_bound is None else x_o_bound
        checked = {"x_o_bound": bound, "end_tolerance": end_tolerance, "dt_alpha": dt_alpha}
        if max_belt_accel is not None:
            checked["max_belt_accel"] = max_belt_accel
        require_positive("controller parameter", checked)
        self.gains = gains
        self.vehicle = vehicle
        self.x_o_bound = bound
        self.max_belt_accel = max_belt_accel
        self.end_tolerance = end_tolerance
        self.dt_alpha = dt_alpha
        self.drift = drift
        self._last: tuple[float, float, float] | None = None  # (t, right, left) of the previous command

    def reset(self) -> None:
        self._last = None

    def command(self, trajectory: Trajectory, t: float, pose: Pose2D, robot: VirtualRobot) -> ControlOutput:
        check_pose(t, pose)
        if robot.tread <= 0.0:
            raise VtrackError(f"virtual tread must be > 0 to steer (paper Eq. 18), got {robot.tread!r} m")
        x_o = min(self.x_o_bound, max(-self.x_o_bound, robot.x))
        y_o = robot.y
        drift = 0.0 if self.drift is None else self.drift()
        if not math.isfinite(drift):
            raise NonFiniteError(f"lateral drift must be finite, got {drift!r}")
        target, point, clipped = target_values(trajectory, t, x_o, y_o, self.dt_alpha, MAX_SIN_ALPHA, drift)
        ox, oy = rotate(pose.theta, x_o, y_o)
        v_ref, omega_ref = kanayama_values(target[0], target[1], target[2], target[3], target[4],
                                           pose.x + ox, pose.y + oy, pose.theta, self.gains)
        right, left = belt_speeds(v_ref, omega_ref, robot.tread)
        right, left, saturated = saturate_belts(right, left, self.vehicle.max_belt_speed)
        if self.max_belt_accel is not None:
            right, left, limited = self._rate_limit(t, right, left, self.max_belt_accel)
            saturated = saturated or limited
        error = tracking_error(point, pose)
        return ControlOutput(
            command=BeltCommand(left, right, saturated, v_ref, omega_ref),
            error=error,
            target=VirtualTarget(*target),
            alpha=target[5],
            finished=end_reached(trajectory, t, error, self.end_tolerance),
            alpha_clipped=clipped,
        )

    def _rate_limit(self, t: float, right: float, left: float, accel: float) -> tuple[float, float, bool]:
        """Move from the previous command by at most accel * dt on either belt, in the same direction.

        The first command after reset, or one at an earlier time than the previous, is not limited.
        """
        last = self._last
        self._last = (t, right, left)
        if last is None or t <= last[0]:
            return right, left, False
        step = accel * (t - last[0])
        d_right, d_left = right - last[1], left - last[2]
        largest = max(abs(d_right), abs(d_left))
        if largest <= step:
            return right, left, False
        scale = step / largest
        right, left = last[1] + scale * d_right, last[2] + scale * d_left
        self._last = (t, right, left)
        return right, left, True
