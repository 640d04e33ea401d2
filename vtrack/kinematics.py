"""The virtual wheeled robot of paper Section 2: a slipping tracked vehicle seen as an ideal diff drive.

A skid-steered body turning with slip still moves rigidly, so one body point O' has no lateral
velocity and the tracks behave like the wheels of a differential drive centred there with a
virtual tread T'. Measuring (x_o', y_o', T') from body motion and belt speeds (Eq. 6), and mapping
virtual-robot speeds to belt speeds and back (Eqs. 5 and 18), is all the controller needs.

Belt-speed tuples follow the paper's order, RIGHT first: ``(v_r, v_l)``. REP-103 signs: the left
track is at y = +gauge/2, yaw rate positive counter-clockwise, so turning left means v_r > v_l.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.geometry import Pose2D, rotate


class UnobservableError(VtrackError):
    """The motion carries no information on the virtual robot (|omega| too small for Eq. 6)."""


def _require_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise NonFiniteError(f"{name} must be finite, got {value!r}")


@dataclass(frozen=True, slots=True)
class VirtualRobot:
    """Virtual centre O' = (x, y) in the body frame (m) and full virtual tread T' (m).

    VirtualRobot(0, 0, gauge) is the ideal differential drive without slip. A measured T' can be
    <= 0 when the ground turns the body against the belts (e.g. on a slope); controllers need T' > 0.
    """

    x: float
    y: float
    tread: float

    def __post_init__(self) -> None:
        _require_finite(x=self.x, y=self.y, tread=self.tread)


@dataclass(frozen=True, slots=True)
class Motion:
    """One measurement of body motion: time (s), velocity of the vehicle centre O in the body frame
    (m/s), yaw rate (rad/s, CCW positive) and belt speeds (m/s, forward positive); `covariance`, when the
    estimator gives it, of (v_ox, v_oy, omega) as (S_xx, S_xy, S_xw, S_yy, S_yw, S_ww)."""

    t: float
    v_ox: float
    v_oy: float
    omega: float
    v_l: float
    v_r: float
    covariance: tuple[float, float, float, float, float, float] | None = None

    def __post_init__(self) -> None:
        _require_finite(t=self.t, v_ox=self.v_ox, v_oy=self.v_oy, omega=self.omega,
                        v_l=self.v_l, v_r=self.v_r)


def virtual_robot(v_ox: float, v_oy: float, omega: float, v_r: float, v_l: float, *,
                  omega_min: float = 1e-3) -> VirtualRobot:
    """The virtual robot realised by a measured motion (paper Eq. 6, y sign corrected for y-left).

    x_o' = -v_oy / w (zero lateral velocity there), y_o' = (2 v_ox - v_r - v_l) / (2 w),
    T' = (v_r - v_l) / w. Raises UnobservableError when |w| < omega_min: the virtual centre runs
    off to infinity as w -> 0 (straight driving), so there is nothing finite to report.
    """
    _require_finite(v_ox=v_ox, v_oy=v_oy, omega=omega, v_r=v_r, v_l=v_l, omega_min=omega_min)
    if omega_min <= 0.0:
        raise VtrackError(f"omega_min must be > 0, got {omega_min!r}")
    if abs(omega) < omega_min:
        raise UnobservableError(
            f"yaw rate {omega!r} rad/s is below {omega_min} rad/s: the virtual robot (paper Eq. 6) "
            f"is unobservable when not turning"
        )
    return VirtualRobot(
        x=-v_oy / omega,
        y=(2.0 * v_ox - v_r - v_l) / (2.0 * omega),
        tread=(v_r - v_l) / omega,
    )


def eq6_covariance(v_ox: float, v_oy: float, omega: float, v_r: float, v_l: float,
                   velocity_cov: tuple[float, float, float, float, float, float],
                   belt_variance: float) -> tuple[float, float, float, float, float, float]:
    """Covariance of the virtual robot (x_o', y_o', T') that paper Eq. 6 measures, to first order: J S J^T
    with J the Jacobian of Eq. 6 w.r.t. (v_ox, v_oy, omega, v_r, v_l) and S the estimator's covariance of
    (v_ox, v_oy, omega), `velocity_cov` = (S_xx, S_xy, S_xw, S_yy, S_yw, S_ww), beside independent belt
    speeds of variance `belt_variance` each. Returns (C_xx, C_xy, C_xT, C_yy, C_yT, C_TT) (m^2).
    omega must be nonzero (the virtual robot is unobservable at omega = 0)."""
    if omega == 0.0:
        raise UnobservableError("Eq. 6's covariance needs a nonzero yaw rate")
    sxx, sxy, sxw, syy, syw, sww = velocity_cov
    inv = 1.0 / omega
    x, y, tread = -v_oy * inv, (2.0 * v_ox - v_r - v_l) * 0.5 * inv, (v_r - v_l) * inv
    # J over (v_ox, v_oy, omega): x (0, -1/w, -x/w), y (1/w, 0, -y/w), T' (0, 0, -T'/w), written out
    # (this runs every control cycle); the belts: dy/dv_r = dy/dv_l = -1/(2w), dT/dv_r = -dT/dv_l = 1/w
    ax, ay, at = -x * inv, -y * inv, -tread * inv
    jx_s = (-inv * sxy + ax * sxw, -inv * syy + ax * syw, -inv * syw + ax * sww)  # J_x S
    jy_s = (inv * sxx + ay * sxw, inv * sxy + ay * syw, inv * sxw + ay * sww)  # J_y S
    belts = belt_variance * inv * inv
    return (-inv * jx_s[1] + ax * jx_s[2], inv * jx_s[0] + ay * jx_s[2], at * jx_s[2],
            inv * jy_s[0] + ay * jy_s[2] + 0.5 * belts, at * jy_s[2], at * at * sww + 2.0 * belts)


def robot_speeds(v_r: float, v_l: float, tread: float) -> tuple[float, float]:
    """Virtual-robot speeds (V_o', w) from belt speeds, RIGHT belt first (paper Eq. 5).

    V_o' = (v_r + v_l) / 2, w = (v_r - v_l) / T'.
    """
    _require_finite(v_r=v_r, v_l=v_l, tread=tread)
    if tread == 0.0:
        raise VtrackError("tread must be non-zero to turn belt speeds into a yaw rate (paper Eq. 5)")
    return 0.5 * (v_r + v_l), (v_r - v_l) / tread


def belt_speeds(v: float, omega: float, tread: float) -> tuple[float, float]:
    """Belt speed references (v_r, v_l), RIGHT belt first, for virtual-robot speeds (paper Eq. 18).

    v_r = V + w T'/2, v_l = V - w T'/2 (the inverse of Eq. 5).
    """
    _require_finite(v=v, omega=omega, tread=tread)
    half = 0.5 * omega * tread
    return v + half, v - half


def saturate_belts(v_r: float, v_l: float, limit: float) -> tuple[float, float, bool]:
    """Scale (v_r, v_l), RIGHT belt first, by one common factor so neither exceeds `limit` (m/s).

    A common factor keeps the ratio v_r : v_l and hence the commanded curvature w / V: the vehicle
    slows down on the intended path instead of leaving it. Returns (v_r, v_l, saturated).
    """
    _require_finite(v_r=v_r, v_l=v_l, limit=limit)
    if limit <= 0.0:
        raise VtrackError(f"belt speed limit must be > 0, got {limit!r}")
    peak = max(abs(v_r), abs(v_l))
    if peak <= limit:
        return v_r, v_l, False
    scale = limit / peak
    return v_r * scale, v_l * scale, True


def advance_pose(pose: Pose2D, robot: VirtualRobot, v_r: float, v_l: float, h: float) -> Pose2D:
    """The vehicle-centre pose after `h` seconds of belts held at (v_r, v_l) on a body that moves as
    the fixed virtual robot `robot` (paper Eq. 5): its centre O' runs an exact arc, so no integration
    error enters (zero-order hold, as a controller's commands are)."""
    v, w = robot_speeds(v_r, v_l, robot.tread)
    ox, oy = rotate(pose.theta, robot.x, robot.y)
    x, y, theta = pose.x + ox, pose.y + oy, pose.theta + w * h
    if abs(w) > 1e-12:
        x += v / w * (math.sin(theta) - math.sin(pose.theta))
        y -= v / w * (math.cos(theta) - math.cos(pose.theta))
    else:
        x += v * h * math.cos(pose.theta)
        y += v * h * math.sin(pose.theta)
    ox, oy = rotate(theta, robot.x, robot.y)
    return Pose2D(x - ox, y - oy, theta)
