"""Regulated pure pursuit on the vehicle centre: the baseline a ROS user would pick (Nav2's controller).

After Macenski et al. 2023, "Regulated Pure Pursuit for Robot Path Tracking": steer along the arc to a
carrot a lookahead distance ahead on the path, the lookahead proportional to speed, the speed
reduced on tight arcs and when approaching the end. It assumes an ideal differential drive with the
physical gauge.

Nav2's controller follows a path, not a timed trajectory; given one, a user keeps time as well: the
speed is the trajectory's V_d at the clock's time (regulated as above) plus a bounded feedback on
the along-track error against the clock's point, and the progress along the path never falls behind
that point, so the carrot is always ahead of where the vehicle should be. The steering stays
geometric.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right

import numpy as np

from vtrack.controllers import (
    DEFAULT_END_TOLERANCE,
    BeltCommand,
    ControlOutput,
    check_pose,
    end_reached,
    tracking_error,
)
from vtrack.errors import VtrackError, require_positive
from vtrack.geometry import Pose2D, rotate_inverse
from vtrack.kinematics import VirtualRobot, belt_speeds, saturate_belts
from vtrack.trajectory import Trajectory
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams


class RegulatedPurePursuit:
    """Nav2-style regulated pure pursuit implementing the `Controller` protocol (it ignores `robot`).

    Defaults are Nav2's (lookahead 1.5 s within 0.3-0.9 m, regulation below 0.9 m radius, approach
    scaling over 0.6 m, for ~0.5 m/s robots) scaled to this 0.3 m/s, 0.25 m gauge crawler: lookahead
    1 s of travel within 0.2-0.6 m, regulation below a 0.3 m radius down to 0.05 m/s, approach scaling
    over the last 0.15 m (the trajectories already ramp down to v_min at their end).

    Timekeeping: along_gain (1/s) on the along-track error, like Kanayama's K_x (2 /s, a 0.5 s time
    constant), the feedback bounded to +-max_along_speed (m/s), a third of the cruise speed.
    """

    def __init__(self, vehicle: VehicleParams = DEFAULT_VEHICLE, lookahead_time: float = 1.0,
                 min_lookahead: float = 0.2, max_lookahead: float = 0.6, regulated_min_radius: float = 0.3, *,
                 regulated_min_speed: float = 0.05, approach_distance: float = 0.15,
                 approach_min_speed: float = 0.03, end_tolerance: float = DEFAULT_END_TOLERANCE,
                 along_gain: float = 2.0, max_along_speed: float = 0.1) -> None:
        parameters = {"lookahead_time": lookahead_time, "min_lookahead": min_lookahead,
                      "max_lookahead": max_lookahead, "regulated_min_radius": regulated_min_radius,
                      "regulated_min_speed": regulated_min_speed, "approach_distance": approach_distance,
                      "approach_min_speed": approach_min_speed, "end_tolerance": end_tolerance,
                      "along_gain": along_gain, "max_along_speed": max_along_speed}
        require_positive("pure pursuit parameter", parameters)
        if min_lookahead > max_lookahead:
            raise VtrackError(f"min_lookahead {min_lookahead} m must not exceed "
                              f"max_lookahead {max_lookahead} m")
        self.vehicle = vehicle
        self.lookahead_time = lookahead_time
        self.min_lookahead = min_lookahead
        self.max_lookahead = max_lookahead
        self.regulated_min_radius = regulated_min_radius
        self.regulated_min_speed = regulated_min_speed
        self.approach_distance = approach_distance
        self.approach_min_speed = approach_min_speed
        self.end_tolerance = end_tolerance
        self.along_gain = along_gain
        self.max_along_speed = max_along_speed
        self._trajectory: Trajectory | None = None
        self._path: tuple[list[float], list[float], list[float]] = ([], [], [])  # x, y, arc length
        self._times: list[float] = []
        self._index = 0

    def reset(self) -> None:
        self._trajectory = None
        self._index = 0

    @property
    def progress(self) -> float:
        """Arc length (m) of the path point the last command steered from: the one closest to the
        vehicle, or the clock's point when the vehicle is behind it."""
        return self._path[2][self._index] if self._trajectory is not None else 0.0

    def command(self, trajectory: Trajectory, t: float, pose: Pose2D, robot: VirtualRobot) -> ControlOutput:
        check_pose(t, pose)
        if trajectory is not self._trajectory:
            self._follow(trajectory)
        s = self._path[2]
        point = trajectory.sample_tuple(t)
        # Progress never falls behind the clock's point (the sample at or before t).
        self._index = max(self._index, bisect_right(self._times, point[0]) - 1)
        i = self._closest(pose)
        speed = point[4]
        lookahead = min(self.max_lookahead, max(self.min_lookahead, speed * self.lookahead_time))
        cx, cy = self._carrot(s[i] + lookahead)
        fx, fy = rotate_inverse(pose.theta, cx - pose.x, cy - pose.y)
        distance2 = fx * fx + fy * fy
        curvature = 2.0 * fy / distance2 if distance2 > 1e-12 else 0.0
        v = speed
        if abs(curvature) * self.regulated_min_radius > 1.0:  # radius below the regulation radius
            v = max(min(v, self.regulated_min_speed), v / (abs(curvature) * self.regulated_min_radius))
        remaining = s[-1] - s[i]
        if remaining < self.approach_distance:
            v = max(min(v, self.approach_min_speed), v * remaining / self.approach_distance)
        error = tracking_error(point, pose)
        bound = self.max_along_speed
        v = max(0.0, v + min(bound, max(-bound, self.along_gain * error.x)))
        omega = v * curvature
        right, left = belt_speeds(v, omega, self.vehicle.gauge)
        right, left, saturated = saturate_belts(right, left, self.vehicle.max_belt_speed)
        return ControlOutput(
            command=BeltCommand(left, right, saturated, v, omega),
            error=error,
            target=None,
            alpha=0.0,
            finished=end_reached(trajectory, t, error, self.end_tolerance),
        )

    def _follow(self, trajectory: Trajectory) -> None:
        a = trajectory.arrays()
        steps = np.hypot(np.diff(a["x"]), np.diff(a["y"]))
        s = np.concatenate(([0.0], np.cumsum(steps)))
        self._trajectory = trajectory
        self._path = (a["x"].tolist(), a["y"].tolist(), s.tolist())
        self._times = a["t"].tolist()
        self._index = 0

    def _closest(self, pose: Pose2D) -> int:
        """Advance the progress index while the next path sample is closer (progress never goes back),
        so a self-crossing path (figure-eight) is followed in order."""
        xs, ys = self._path[0], self._path[1]
        i, last = self._index, len(xs) - 1
        best = (xs[i] - pose.x) ** 2 + (ys[i] - pose.y) ** 2
        while i < last:
            d = (xs[i + 1] - pose.x) ** 2 + (ys[i + 1] - pose.y) ** 2
            if d > best:
                break
            i, best = i + 1, d
        self._index = i
        return i

    def _carrot(self, arc: float) -> tuple[float, float]:
        """The path point at arc length `arc`, interpolated, or the end of the path."""
        xs, ys, s = self._path
        j = bisect_left(s, arc)
        if j >= len(s):
            return xs[-1], ys[-1]
        if j == 0:
            return xs[0], ys[0]
        f = (arc - s[j - 1]) / (s[j] - s[j - 1])
        return xs[j - 1] + f * (xs[j] - xs[j - 1]), ys[j - 1] + f * (ys[j] - ys[j - 1])
