"""Planar poses and rotations (paper Eq. 13), REP-103: yaw counter-clockwise positive."""

from __future__ import annotations

import math
from dataclasses import dataclass


def wrap_angle(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def rotate(theta: float, x: float, y: float) -> tuple[float, float]:
    """R(theta) [x, y]^T, the rotation matrix of paper Eq. 13."""
    c, s = math.cos(theta), math.sin(theta)
    return c * x - s * y, s * x + c * y


def rotate_inverse(theta: float, x: float, y: float) -> tuple[float, float]:
    """R(theta)^T [x, y]^T: a world-frame vector expressed in a frame of heading theta."""
    c, s = math.cos(theta), math.sin(theta)
    return c * x + s * y, -s * x + c * y


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose in the world frame (m, m, rad)."""

    x: float
    y: float
    theta: float

    def compose(self, other: Pose2D) -> Pose2D:
        """This pose followed by `other` expressed in this pose's frame."""
        dx, dy = rotate(self.theta, other.x, other.y)
        return Pose2D(self.x + dx, self.y + dy, wrap_angle(self.theta + other.theta))
