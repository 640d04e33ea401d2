"""Kanayama's tracking rule applied to the virtual robot (paper Section 3.2, Eqs. 15 and 17).

The rule is stable for a differential drive, which the virtual robot is; it is applied at the
virtual centre O' with the error in the robot's current frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vtrack.errors import NonFiniteError, require_positive
from vtrack.geometry import Pose2D, rotate_inverse, wrap_angle
from vtrack.virtual_trajectory import VirtualTarget


@dataclass(frozen=True, slots=True)
class KanayamaGains:
    """Feedback gains of Eq. 17: kx (1/s), ky (1/m^2), ktheta (1/m)."""

    kx: float
    ky: float
    ktheta: float

    def __post_init__(self) -> None:
        require_positive("Kanayama gain", {"kx": self.kx, "ky": self.ky, "ktheta": self.ktheta})

    @classmethod
    def from_damping(cls, zeta: float, omega_n: float, v_nominal: float,
                     time_constant_x: float) -> KanayamaGains:
        """Gains from the error dynamics the paper describes for a straight line at speed V.

        1/kx is the time constant of the along-track error; the lateral error is a second-order
        system with natural frequency V sqrt(ky) and damping ratio ktheta / (2 sqrt(ky)).
        """
        require_positive("Kanayama design parameter", {
            "zeta": zeta, "omega_n": omega_n, "v_nominal": v_nominal, "time_constant_x": time_constant_x})
        ky = (omega_n / v_nominal) ** 2
        return cls(kx=1.0 / time_constant_x, ky=ky, ktheta=2.0 * zeta * math.sqrt(ky))


DEFAULT_GAINS = KanayamaGains.from_damping(zeta=1.0, omega_n=2.0, v_nominal=0.3, time_constant_x=0.5)
"""Defaults for the crawler (0.3 m/s, gauge 0.25 m) at 100 Hz: kx = 2 /s, ky = 44.4 /m^2, ktheta = 13.3 /m.

Critically damped lateral error with a 2 rad/s natural frequency (settles in ~2.5 s, no overshoot)
and a 0.5 s along-track time constant. The fastest closed-loop pole, V ktheta = 4 rad/s, is 25 times
below the 100 Hz control rate (a 10-30 ms sensing and actuation delay costs < 10 deg of phase), and a
0.2 m lateral error asks V ky y_e = 2.7 rad/s: belts 0.3 +- 0.34 m/s with the slipping tread 0.25 m,
inside the 1 m/s limit.
"""


def kanayama(target: VirtualTarget, pose: Pose2D, gains: KanayamaGains) -> tuple[float, float]:
    """Reference speeds (V_o'ref, w_o'ref) of the virtual robot at `pose` (its centre O', paper Eqs. 15, 17).

    p_e = R(theta_o')^T (p_o'd - p_o') (the paper's R(theta_o'd) is a typo),
    theta_e = wrap(theta_o'd - theta_o');
    V_ref = V_o'd cos(theta_e) + kx x_e, w_ref = w_o'd + V_o'd (ky y_e + ktheta sin(theta_e)).
    """
    return kanayama_values(target.x, target.y, target.theta, target.v, target.omega,
                           pose.x, pose.y, pose.theta, gains)


def kanayama_values(x_d: float, y_d: float, theta_d: float, v_d: float, omega_d: float,
                    x: float, y: float, theta: float, gains: KanayamaGains) -> tuple[float, float]:
    """`kanayama` on plain floats, for control loops."""
    x_e, y_e = rotate_inverse(theta, x_d - x, y_d - y)
    theta_e = wrap_angle(theta_d - theta)
    v_ref = v_d * math.cos(theta_e) + gains.kx * x_e
    omega_ref = omega_d + v_d * (gains.ky * y_e + gains.ktheta * math.sin(theta_e))
    if not (math.isfinite(v_ref) and math.isfinite(omega_ref)):
        raise NonFiniteError(f"Kanayama rule got non-finite input: target ({x_d!r}, {y_d!r}, {theta_d!r}, "
                             f"{v_d!r}, {omega_d!r}), pose ({x!r}, {y!r}, {theta!r})")
    return v_ref, omega_ref
