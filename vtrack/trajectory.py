"""Desired trajectories of the vehicle centre (paper Section 3.1), validated once and sampled fast.

A trajectory is (t, x, y, theta, V, omega) per sample, with V > 0 (the paper's assumption for
Kanayama's convergence) and positions and heading consistent with the speeds (Eqs. 8-10). Every
refusal is a TrajectoryError naming the field, the sample index and the value, so an operator can
fix an upload from the message alone.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vtrack.errors import InfeasibleError, NonFiniteError, TrajectoryError, require_positive
from vtrack.geometry import Pose2D, wrap_angle
from vtrack.vehicle import VehicleParams

FIELDS = ("t", "x", "y", "theta", "v", "omega")
DEFAULT_CONSISTENCY_TOL = 0.05
"""Allowed drift (m for x, y; rad for theta) between the samples and their integrated speeds."""
DEFAULT_MAX_SAMPLES = 100_000
STANDARD_GRAVITY = 9.80665
TREAD_MARGIN = 1.4
"""Virtual tread T'_max / gauge that the yaw-acceleration limit allows for (turning on firm ground
expands the tread 1.1-1.3 times; sand and grass more)."""
YAW_ACCEL_SHARE = 0.25
"""Share of the belts' acceleration a trajectory may spend on yaw acceleration: the rest is left for
the feedback, the drives' lag (30-50 ms) and wider treads on soft ground (measured: docs/benchmark.md)."""
_UNITS = {"t": "s", "x": "m", "y": "m", "theta": "rad", "v": "m/s", "omega": "rad/s"}


@dataclass(frozen=True, slots=True)
class TrajectoryPoint:
    """The desired state of the vehicle centre at time t (world frame, SI units)."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


@dataclass(frozen=True, slots=True)
class TrajectoryLimits:
    """What a trajectory may ask of the vehicle; refusals name the limit.

    consistency_tol bounds the drift between the samples and the integral of their speeds
    (Eqs. 8-10, trapezoid rule), in metres for x, y and radians for theta. max_yaw_accel (rad/s^2,
    None: unbounded) is a bound for trajectory generators (paths.through_waypoints sizes its clothoids
    by it); samples are not checked against it, since differentiating uploaded samples amplifies
    their rounding.
    """

    max_speed: float
    max_yaw_rate: float
    max_lateral_accel: float
    max_samples: int = DEFAULT_MAX_SAMPLES
    consistency_tol: float = DEFAULT_CONSISTENCY_TOL
    max_yaw_accel: float | None = None

    def __post_init__(self) -> None:
        names = ["max_speed", "max_yaw_rate", "max_lateral_accel", "consistency_tol"]
        if self.max_yaw_accel is not None:
            names.append("max_yaw_accel")
        require_positive("trajectory limit", {name: getattr(self, name) for name in names}, TrajectoryError)
        if self.max_samples < 2:
            raise TrajectoryError(f"trajectory limit max_samples must be >= 2, got {self.max_samples!r}")

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams, *,
                     max_lateral_accel: float | None = None) -> TrajectoryLimits:
        """Limits of an ideal differential drive with this vehicle's belts.

        max_speed is the belt speed limit, max_yaw_rate = 2 v_max / gauge (turning on the spot with
        both belts at the limit). The default lateral acceleration 0.25 g keeps the centripetal force
        well inside the lateral friction of loose soil (mu ~ 0.4-0.6), so the body does not slide out.
        max_yaw_accel: the belts differ by T' d(omega)/dt (paper Eq. 18), so with a virtual tread up
        to TREAD_MARGIN gauges they can follow YAW_ACCEL_SHARE x max_belt_accel / (T'_max / 2)
        (2.9 rad/s^2 for the default crawler).
        """
        lateral = 0.25 * STANDARD_GRAVITY if max_lateral_accel is None else max_lateral_accel
        return cls(
            max_speed=vehicle.max_belt_speed,
            max_yaw_rate=2.0 * vehicle.max_belt_speed / vehicle.gauge,
            max_lateral_accel=lateral,
            max_yaw_accel=YAW_ACCEL_SHARE * vehicle.max_belt_accel / (0.5 * TREAD_MARGIN * vehicle.gauge),
        )


class Trajectory:
    """A validated, immutable desired trajectory; build it with `Trajectory.from_samples`."""

    __slots__ = ("_arrays", "_limits", "_lists")

    def __init__(self, arrays: dict[str, np.ndarray], limits: TrajectoryLimits | None) -> None:
        """Internal: takes already validated arrays. Use `from_samples`."""
        for array in arrays.values():
            array.setflags(write=False)
        self._arrays = arrays
        self._limits = limits
        # Python lists make `sample` a bisect plus scalar math, ~1 us instead of numpy's ~10 us.
        self._lists = tuple(arrays[name].tolist() for name in FIELDS)

    @classmethod
    def from_samples(cls, t: Sequence[float] | np.ndarray, x: Sequence[float] | np.ndarray,
                     y: Sequence[float] | np.ndarray, theta: Sequence[float] | np.ndarray,
                     v: Sequence[float] | np.ndarray, omega: Sequence[float] | np.ndarray, *,
                     limits: TrajectoryLimits | None = None) -> Trajectory:
        """Validate the samples (see the module docstring) and build the trajectory.

        Without limits only the structure, V > 0 and consistency (default tolerance) are checked.
        """
        columns = {"t": t, "x": x, "y": y, "theta": theta, "v": v, "omega": omega}
        max_samples = DEFAULT_MAX_SAMPLES if limits is None else limits.max_samples
        arrays = {name: _as_column(name, values, max_samples) for name, values in columns.items()}
        _validate(arrays, limits)
        return cls(arrays, limits)

    def __len__(self) -> int:
        return len(self._lists[0])

    def __repr__(self) -> str:
        return f"Trajectory({len(self)} samples, {self.duration:.3f} s)"

    @property
    def duration(self) -> float:
        """Time of the last sample (s); the first is at 0."""
        return self._lists[0][-1]

    @property
    def limits(self) -> TrajectoryLimits | None:
        """The limits the trajectory was validated against (None: structure and consistency only)."""
        return self._limits

    @property
    def start(self) -> TrajectoryPoint:
        """The first sample, as `sample(0)` gives it (heading wrapped)."""
        return self.sample(0.0)

    @property
    def end(self) -> TrajectoryPoint:
        """The last sample, as `sample(duration)` gives it (heading wrapped)."""
        return self.sample(self.duration)

    def arrays(self) -> dict[str, np.ndarray]:
        """The columns t, x, y, theta, v, omega as read-only numpy arrays."""
        return dict(self._arrays)

    def sample(self, t: float) -> TrajectoryPoint:
        """The desired state at time t: linear interpolation, heading on the circle, clamped at the ends."""
        return TrajectoryPoint(*self.sample_tuple(t))

    def sample_tuple(self, t: float) -> tuple[float, float, float, float, float, float]:
        """`sample` as a plain (t, x, y, theta, v, omega) tuple, for control loops (no allocation of a point).

        theta is wrapped to [-pi, pi); t is clamped to [0, duration].
        """
        ts, xs, ys, thetas, vs, omegas = self._lists
        if not t > 0.0:  # also catches NaN
            if t != t:
                raise NonFiniteError("trajectory sample time must be finite, got nan")
            return 0.0, xs[0], ys[0], wrap_angle(thetas[0]), vs[0], omegas[0]
        last = len(ts) - 1
        if t >= ts[last]:
            return ts[last], xs[last], ys[last], wrap_angle(thetas[last]), vs[last], omegas[last]
        i = bisect_right(ts, t) - 1
        t0 = ts[i]
        f = (t - t0) / (ts[i + 1] - t0)
        th0 = thetas[i]
        return (
            t,
            xs[i] + f * (xs[i + 1] - xs[i]),
            ys[i] + f * (ys[i + 1] - ys[i]),
            wrap_angle(th0 + f * wrap_angle(thetas[i + 1] - th0)),
            vs[i] + f * (vs[i + 1] - vs[i]),
            omegas[i] + f * (omegas[i + 1] - omegas[i]),
        )

    def transformed(self, pose: Pose2D) -> Trajectory:
        """This trajectory, given in a vehicle frame, expressed in the world frame where that frame is `pose`.

        Speeds are frame-independent and consistency (Eqs. 8-10) is invariant under a rigid motion,
        so the result needs no re-validation.
        """
        for name in ("x", "y", "theta"):
            if not math.isfinite(getattr(pose, name)):
                raise NonFiniteError(f"pose {name} must be finite, got {getattr(pose, name)!r}")
        a = self._arrays
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        arrays = dict(a)
        arrays["x"] = pose.x + c * a["x"] - s * a["y"]
        arrays["y"] = pose.y + s * a["x"] + c * a["y"]
        arrays["theta"] = a["theta"] + pose.theta
        return Trajectory(arrays, self._limits)


def check_feasible(trajectory: Trajectory, x_o_bound: float) -> None:
    """Refuse a trajectory whose altered heading (paper Eq. 11) may have no solution.

    sin(alpha) = x_o' omega / V needs |x_o' omega| < V for every |x_o'| <= x_o_bound; raises
    InfeasibleError naming the first sample where |x_o_bound * omega| >= V.
    """
    if not math.isfinite(x_o_bound) or x_o_bound < 0.0:
        raise InfeasibleError(f"x_o_bound must be finite and >= 0, got {x_o_bound!r}")
    a = trajectory.arrays()
    bad = np.flatnonzero(np.abs(x_o_bound * a["omega"]) >= a["v"])
    if bad.size:
        i = int(bad[0])
        raise InfeasibleError(
            f"trajectory sample {i} (t = {a['t'][i]:.3f} s): v = {a['v'][i]:.4g} m/s at omega = "
            f"{a['omega'][i]:.4g} rad/s turns on a radius of {a['v'][i] / abs(a['omega'][i]):.4g} m, "
            f"not wider than the bound {x_o_bound:.4g} m on |x_o'|, so the altered heading "
            f"(paper Eq. 11) may have no solution; slow down or widen the turn"
        )


def _as_column(name: str, values: Sequence[float] | np.ndarray, max_samples: int) -> np.ndarray:
    """One column as a 1-D float array, or a TrajectoryError saying what is wrong with it."""
    try:
        n = len(values)
    except TypeError:
        raise TrajectoryError(f"trajectory column {name} must be a sequence of numbers") from None
    if n > max_samples:
        raise TrajectoryError(f"trajectory column {name} has {n} samples, more than the limit {max_samples}")
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise TrajectoryError(f"trajectory column {name} must hold numbers only ({exc})") from None
    if array.ndim != 1:
        raise TrajectoryError(f"trajectory column {name} must be one-dimensional, got shape {array.shape}")
    return array


def _refuse(name: str, i: int, value: float, problem: str) -> TrajectoryError:
    return TrajectoryError(f"trajectory sample {i}: {name} = {value!r} {_UNITS[name]} {problem}")


def _first(mask: np.ndarray) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def _validate(a: dict[str, np.ndarray], limits: TrajectoryLimits | None) -> None:
    n = len(a["t"])
    for name in FIELDS:
        if len(a[name]) != n:
            raise TrajectoryError(
                f"trajectory columns must have equal lengths: t has {n} samples, {name} has {len(a[name])}"
            )
    if n < 2:
        raise TrajectoryError(f"a trajectory needs at least 2 samples, got {n}")
    for name in FIELDS:
        i = _first(~np.isfinite(a[name]))
        if i is not None:
            raise _refuse(name, i, float(a[name][i]), "is not finite")
    t, v = a["t"], a["v"]
    if t[0] != 0.0:
        raise _refuse("t", 0, float(t[0]), "must be 0: trajectory time starts at 0")
    i = _first(np.diff(t) <= 0.0)
    if i is not None:
        raise _refuse("t", i + 1, float(t[i + 1]),
                      f"must be greater than the previous sample's {float(t[i])!r} s")
    i = _first(v <= 0.0)
    if i is not None:
        raise _refuse("v", i, float(v[i]), "must be > 0 (paper assumption V_od > 0)")
    if limits is not None:
        _check_limits(a, limits)
    _check_consistency(a, DEFAULT_CONSISTENCY_TOL if limits is None else limits.consistency_tol)


def _check_limits(a: dict[str, np.ndarray], limits: TrajectoryLimits) -> None:
    v, omega = a["v"], a["omega"]
    i = _first(v > limits.max_speed)
    if i is not None:
        raise _refuse("v", i, float(v[i]), f"exceeds the speed limit {limits.max_speed} m/s")
    i = _first(np.abs(omega) > limits.max_yaw_rate)
    if i is not None:
        raise _refuse("omega", i, float(omega[i]),
                      f"exceeds the yaw-rate limit {limits.max_yaw_rate:.4g} rad/s")
    lateral = np.abs(v * omega)
    i = _first(lateral > limits.max_lateral_accel)
    if i is not None:
        raise TrajectoryError(
            f"trajectory sample {i}: lateral acceleration v*omega = {lateral[i]:.4g} m/s^2 exceeds the "
            f"limit {limits.max_lateral_accel:.4g} m/s^2"
        )


def _check_consistency(a: dict[str, np.ndarray], tol: float) -> None:
    """Positions and heading against the trapezoid-rule integrals of paper Eqs. 8-10."""
    t, theta, v, omega = a["t"], a["theta"], a["v"], a["omega"]
    dt = np.diff(t)

    def integral(rate: np.ndarray) -> np.ndarray:
        return np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)))

    # Heading differences are taken on the circle, so wrapped and unwrapped headings both pass.
    heading = theta[0] + np.concatenate(([0.0], np.cumsum(_wrap(np.diff(theta)))))
    checks = (
        ("x", "Eq. 8, the integral of v cos(theta)", a["x"][0] + integral(v * np.cos(heading)), a["x"], "m"),
        ("y", "Eq. 9, the integral of v sin(theta)", a["y"][0] + integral(v * np.sin(heading)), a["y"], "m"),
        ("theta", "Eq. 10, the integral of omega", heading[0] + integral(omega), heading, "rad"),
    )
    for name, equation, integrated, given, unit in checks:
        drift = np.abs(given - integrated)
        i = _first(drift > tol)
        if i is not None:
            raise TrajectoryError(
                f"trajectory sample {i}: {name} = {float(a[name][i])!r} {unit} is inconsistent with the "
                f"speeds: {equation} gives {integrated[i]:.6g} {unit}, {drift[i]:.3g} {unit} away "
                f"(tolerance {tol} {unit})"
            )


def _wrap(angles: np.ndarray) -> np.ndarray:
    return (angles + np.pi) % (2.0 * np.pi) - np.pi
