"""The virtual centre on the unit sphere (paper Section 4, Eqs. 19-21).

The virtual centre (x_o', y_o') = (-v_oy/w, (2 v_ox - v_r - v_l)/(2 w)) runs off to infinity and
comes back from the other side whenever the yaw rate w changes sign. Its homogeneous vector
h = (x_o' w, y_o' w, w) does not: it is a continuous function of the measured velocities. The
paper projects it onto the unit sphere (Eq. 19), where h and -h are the same virtual centre, and
predicts the point's longitude and latitude.

Choice of the polar axis. A longitude/latitude chart is singular at its poles, so the pole must
sit where the motion rarely goes. Three motions are common:
- turning with little slip: h ~ w (x_o', y_o', 1), P_s near the z axis;
- straight driving with longitudinal slip: h ~ (0, v_ox - (v_r+v_l)/2, 0), P_s near the y axis;
- drifting sideways on a slope with w ~ 0: h ~ (-v_oy, small, small), P_s near the x axis.
Angular distance from the pole over sampled motions of each kind (1st percentile / minimum, degrees;
turning |x_o'|,|y_o'| <= 0.1 m, 0.05 <= |w| <= 1.5 rad/s; straight: slip 5-50 mm/s, |w| <= 0.02 rad/s,
|v_oy| <= 5 mm/s; slope: |v_oy| 10-80 mm/s, slip and |w| <= 30 mm/s, 0.03 rad/s):

    pole          turning     straight+slip   slope drift
    z (paper)      0.6 / 0.0   22 / 15         33 / 19
    y             84 / 84       2 / 0.1        33 / 19
    x             84 / 84      67 / 48          4 / 0.2
    (1,0,1)       40 / 39      40 / 31         10 / 1.2

The pole is on the body x axis: beta = atan2(y_s, z_s), gamma = asin(x_s). Turning and straight
driving stay far from it and near the z axis the chart is almost linear in the parameters
(gamma ~ x_o', beta ~ atan(y_o')), which suits a linear time-series model. It is singular only for
pure sideways sliding with neither rotation nor longitudinal slip, the case where x_o' is infinite
and the parameters barely influence the commands (their effect scales with w). Tilted poles gain
a little on slopes but lose much more on straight driving.
"""

from __future__ import annotations

import math

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.geometry import wrap_angle
from vtrack.kinematics import UnobservableError

Vector3 = tuple[float, float, float]


def homogeneous(v_ox: float, v_oy: float, omega: float, v_r: float, v_l: float) -> Vector3:
    """h = (x_o' w, y_o' w, w) = (-v_oy, v_ox - (v_r + v_l)/2, w): paper Eq. 19's numerators.

    The paper's Eq. 19 has the opposite overall sign, which is the same point of the projective
    plane; this form follows NOTES.md (Eq. 6 with y to the left). Finite and continuous through w = 0.
    """
    for name, value in (("v_ox", v_ox), ("v_oy", v_oy), ("omega", omega), ("v_r", v_r), ("v_l", v_l)):
        if not math.isfinite(value):
            raise NonFiniteError(f"homogeneous vector needs finite {name}, got {value!r}")
    return (-v_oy, v_ox - 0.5 * (v_r + v_l), omega)


def project(h: Vector3) -> Vector3:
    """P_s = h / |h|, paper Eq. 19. A zero vector has no direction: UnobservableError."""
    norm = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
    if not math.isfinite(norm):
        raise NonFiniteError(f"homogeneous vector must be finite, got {h!r}")
    if norm == 0.0:
        raise UnobservableError("the motion carries no information on the virtual centre (h = 0)")
    return (h[0] / norm, h[1] / norm, h[2] / norm)


def to_lonlat(p: Vector3) -> tuple[float, float]:
    """(beta, gamma) of a unit vector in the chart with its pole on the body x axis (see module doc)."""
    return math.atan2(p[1], p[2]), math.asin(max(-1.0, min(1.0, p[0])))


def from_lonlat(beta: float, gamma: float) -> Vector3:
    """The unit vector at longitude beta and latitude gamma (inverse of `to_lonlat`)."""
    c = math.cos(gamma)
    return (math.sin(gamma), c * math.sin(beta), c * math.cos(beta))


def _bounded_ratio(num: float, den: float, bound: float) -> float:
    """num / den clipped to [-bound, bound]; 0/0 is 0 (the component carries no information)."""
    if abs(num) > bound * abs(den):
        return math.copysign(bound, num) * math.copysign(1.0, den)
    return 0.0 if den == 0.0 else num / den


def reconstruct(
    beta: float, gamma: float, *, x_bound: float = 1.0, y_bound: float = 1.0
) -> tuple[float, float]:
    """(x_o', y_o') = (x_s / z_s, y_s / z_s), paper Eq. 21, each clipped to its bound (m).

    Near the equator z_s -> 0 the virtual centre is at infinity: the result saturates at the
    bounds, never inf or NaN.
    """
    if not (math.isfinite(beta) and math.isfinite(gamma)):
        raise NonFiniteError(f"sphere coordinates must be finite, got beta={beta!r}, gamma={gamma!r}")
    if not (x_bound > 0.0 and y_bound > 0.0):
        raise VtrackError(f"reconstruction bounds must be > 0, got x_bound={x_bound!r}, y_bound={y_bound!r}")
    x_s, y_s, z_s = from_lonlat(beta, gamma)
    return _bounded_ratio(x_s, z_s, x_bound), _bounded_ratio(y_s, z_s, y_bound)


class SphereTrack:
    """P_s followed over time: the representative of +-h kept continuous, beta unwrapped.

    h and -h are the same virtual centre, so each new point takes the sign whose dot product with
    the previous point is positive; the first point takes the upper hemisphere (z_s >= 0, the
    paper's counter-clockwise plane). Longitude is unwrapped against the previous value, so a
    turn through the chart's pole shows up as a continuous sweep rather than a 2 pi jump.
    """

    def __init__(self) -> None:
        self._point: Vector3 | None = None
        self._beta = 0.0
        self._gamma = 0.0

    @property
    def point(self) -> Vector3 | None:
        """The current representative P_s (None before the first update)."""
        return self._point

    @property
    def beta(self) -> float:
        """Unwrapped longitude (rad); 0 before the first update."""
        return self._beta

    @property
    def gamma(self) -> float:
        """Latitude in [-pi/2, pi/2] (rad); 0 before the first update."""
        return self._gamma

    def reset(self) -> None:
        self._point = None
        self._beta = self._gamma = 0.0

    def update(self, h: Vector3) -> tuple[float, float]:
        """Project h (Eq. 19), keep the representative continuous and return (beta, gamma)."""
        p = project(h)
        previous = self._point
        if previous is None:
            flip = p[2] < 0.0 or (p[2] == 0.0 and p[1] < 0.0)
        else:
            flip = p[0] * previous[0] + p[1] * previous[1] + p[2] * previous[2] < 0.0
        if flip:
            p = (-p[0], -p[1], -p[2])
        beta, gamma = to_lonlat(p)
        if previous is not None:
            beta = self._beta + wrap_angle(beta - self._beta)
        self._point, self._beta, self._gamma = p, beta, gamma
        return beta, gamma
