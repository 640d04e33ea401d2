"""The virtual desired trajectory (paper Section 3.1-3.2, Eqs. 11-14): what the virtual robot must track
so that the vehicle centre follows the desired trajectory despite slip.

With slip the body cannot point along its path: its centre moves sideways at -x_o' w. Eq. 11 turns
the desired heading by alpha so that this sideways motion is what the path needs, and Eqs. 12-14
move the target from the vehicle centre to the virtual centre O'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vtrack.errors import InfeasibleError, NonFiniteError, VtrackError
from vtrack.geometry import rotate, wrap_angle
from vtrack.kinematics import VirtualRobot
from vtrack.trajectory import Trajectory

DEFAULT_DT_ALPHA = 0.01
"""Time step (s) of the finite difference giving d(alpha)/dt in Eq. 14."""
MAX_SIN_ALPHA = 0.99
"""Clip of sin(alpha) in the loop when Eq. 11 has no solution (alpha ~ 82 deg): degrade, never raise."""


def altered_heading(x_o: float, omega_d: float, v_d: float, drift: float = 0.0) -> float:
    """Heading alteration alpha (rad) with sin(alpha) = (x_o' omega_od - v_drift) / V_od (paper Eq. 11,
    extended by the drift term).

    The extension (not in the paper): v_drift = v_oy + x_o' omega is the body's lateral velocity that
    rotation about the virtual centre does not explain, e.g. sliding down a lateral slope on a straight
    line, where omega = 0 puts the centre at infinity and the paper's alpha is 0 whatever x_o' is. The
    body then crabs just enough to cancel it. drift = 0 is the paper's Eq. 11.

    Raises InfeasibleError when |x_o' omega_od - v_drift| >= V_od: no heading lets the vehicle centre
    follow the path (for drift = 0: the virtual centre lies beyond the turn's centre).
    """
    if not (math.isfinite(x_o) and math.isfinite(omega_d) and math.isfinite(v_d) and math.isfinite(drift)):
        raise NonFiniteError(f"altered heading needs finite inputs, got x_o={x_o!r}, omega_d={omega_d!r}, "
                             f"v_d={v_d!r}, drift={drift!r}")
    lateral = x_o * omega_d - drift
    if abs(lateral) >= v_d:
        raise InfeasibleError(
            f"altered heading (paper Eq. 11) has no solution: |x_o' omega - v_drift| = |{x_o:.4g} m * "
            f"{omega_d:.4g} rad/s - {drift:.4g} m/s| = {abs(lateral):.4g} m/s is not below V = {v_d:.4g} m/s"
        )
    return math.asin(lateral / v_d)


@dataclass(frozen=True, slots=True)
class VirtualTarget:
    """The virtual robot's desired state: centre O' (world, m), heading, speeds, and the alteration alpha."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    alpha: float


def virtual_target(trajectory: Trajectory, t: float, robot: VirtualRobot, *,
                   dt_alpha: float = DEFAULT_DT_ALPHA, drift: float = 0.0) -> VirtualTarget:
    """The virtual desired trajectory at time t for this virtual robot (paper Eqs. 11-14).

    p_o'd = p_od + R(theta_od + alpha) p_o', theta_o'd = theta_od + alpha,
    omega_o'd = omega_od + d(alpha)/dt (central difference over dt_alpha with the same x_o' and drift),
    V_o'd = V_od cos(alpha) - omega_o'd y_o'. alpha includes the drift extension of `altered_heading`.
    Raises InfeasibleError where Eq. 11 has no solution.
    """
    target, _, _ = target_values(trajectory, t, robot.x, robot.y, dt_alpha, max_sin=None, drift=drift)
    return VirtualTarget(*target)


def target_values(trajectory: Trajectory, t: float, x_o: float, y_o: float, dt_alpha: float,
                  max_sin: float | None, drift: float = 0.0
                  ) -> tuple[tuple[float, ...], tuple[float, ...], bool]:
    """`virtual_target` as plain floats for control loops, optionally clipping Eq. 11.

    Returns ((x, y, theta, v, omega, alpha) of the virtual target, the trajectory sample
    (t, x, y, theta, v, omega) of the vehicle centre, clipped). With max_sin=None an infeasible
    alpha raises InfeasibleError; otherwise |sin(alpha)| is clipped to max_sin and clipped is True.
    """
    if not math.isfinite(t):
        raise NonFiniteError(f"trajectory time must be finite, got {t!r}")
    if not (math.isfinite(dt_alpha) and dt_alpha > 0.0):
        raise VtrackError(f"dt_alpha must be finite and > 0, got {dt_alpha!r}")
    point = trajectory.sample_tuple(t)
    tc, xd, yd, thd, vd, wd = point
    alpha, clipped = _alpha(x_o, wd, vd, max_sin, drift)
    half = 0.5 * dt_alpha
    t_lo, t_hi = max(0.0, tc - half), min(trajectory.duration, tc + half)
    lo, hi = trajectory.sample_tuple(t_lo), trajectory.sample_tuple(t_hi)
    alpha_lo, clipped_lo = _alpha(x_o, lo[5], lo[4], max_sin, drift)
    alpha_hi, clipped_hi = _alpha(x_o, hi[5], hi[4], max_sin, drift)
    omega = wd + (alpha_hi - alpha_lo) / (t_hi - t_lo)
    heading = thd + alpha
    dx, dy = rotate(heading, x_o, y_o)
    target = (xd + dx, yd + dy, wrap_angle(heading), vd * math.cos(alpha) - omega * y_o, omega, alpha)
    return target, point, clipped or clipped_lo or clipped_hi


def _alpha(x_o: float, omega_d: float, v_d: float, max_sin: float | None, drift: float) -> tuple[float, bool]:
    if max_sin is None:
        return altered_heading(x_o, omega_d, v_d, drift), False
    ratio = (x_o * omega_d - drift) / v_d
    if abs(ratio) <= max_sin:
        return math.asin(ratio), False
    return math.copysign(math.asin(max_sin), ratio), True
