"""State estimation: an extended Kalman filter (filterpy) fusing the crawler's sensors.

Paper Eq. 6 needs the body velocity of the vehicle centre (v_ox, v_oy, omega) and the controller
needs the pose; no sensor gives either cleanly. State (world frame for the pose, body frame for
the velocities, REP-103):

    x, y, theta, v_ox, v_oy, omega, b_gyro, b_ax, b_ay, g_x, g_y

b_gyro is the gyro's yaw-rate bias, (b_ax, b_ay) the accelerometer's body-frame bias and
(g_x, g_y) a world-frame horizontal specific force: gravity on a slope fixed in the world, which
a body-frame bias could not follow while the vehicle turns.

Why an EKF, not a UKF: every measurement is linear in this state and the only nonlinearity is
the rotation in the motion model, mild over a 10 ms step; the EKF costs one Jacobian per cycle
where the UKF would push 23 sigma points through the model, and the cycle budget is 200 us.

Sensors. The accelerometer is the process input (the velocities integrate the measured specific
force minus the biases, with the Coriolis terms); without fresh accelerometer data the velocities
follow a random walk instead. The gyro measures omega + b_gyro. The belts give a deliberately loose
pseudo-measurement of v_ox ((v_l + v_r)/2) and omega ((v_r - v_l)/gauge): tracks slip, so they only
anchor the filter when nothing better arrives; they are stored for Eq. 6. The ground-speed sensor
measures (v_ox, v_oy) (quality 0 frames are skipped and do not count as the sensor being alive;
lower quality inflates the noise). Pose fixes come late: `pose(t, ...)` takes the time the fix refers
to (the caller subtracts the localiser's latency), the filter compares it with its own estimate at
that time (interpolated in a ring buffer, shifted by every correction made since) and applies that
innovation to the current state (the usual delayed-measurement approximation), heading residual
wrapped. The first fix sets the pose outright: before it the heading is unknown, and through the
accelerometer's world-frame slope term the EKF could otherwise believe a wrong heading.

On filterpy: the filter is a filterpy ExtendedKalmanFilter whose predict_x is this motion model
(it also sets the Jacobian F and Q); the update is filterpy.kalman.update (Joseph form) on the
stacked, gated measurement.

Cost. Measurements are queued and fused when `estimate(t)` is called: all samples within one
`batch_window` share one predict and one stacked update (a sensor's samples in a batch are
averaged), so a 100 Hz cycle with ~6 frames costs one filterpy predict and one update. Each
sensor's part of the innovation is Mahalanobis-gated (chi-square at gate_probability) against the
prior before the update; rejections are counted per sensor.

Noise larger than configured (robot_localization's per-sensor covariances, set too optimistic).
Each measured row's noise variance is its configured value times max(1, lambda), lambda estimated
online by covariance matching of the innovations (innovation-based adaptive estimation, Mehra 1972;
Mohamed & Schwarz 1999, J. Geodesy 73:193): E[y^2] = H P H^T + R, so q = (y^2 - H P H^T) / R_configured
is a sample of lambda. q enters an exponential average over `noise_window` samples, weighted by R / S,
the share of the innovation's variance the sensor's noise explains (a gyro whose prior is loose says
nothing about its noise), with y^2 winsorised at the 1-dof gate times S so that one outlier moves
lambda by a bounded step. Rejected samples feed the average too: else a sensor 4x noisier than
configured would be rejected for ever. The bound is the safety: lambda <= noise_scale_max^2, and an
absolute sensor (pose, ground velocity) whose samples fail the gate even at that bound,
max_consecutive_rejections times in a row, means the filter is lost (a jump, a wrong sign, a frozen
or garbage sensor): diverged, with the reason.

A crawler that goes silent (every required sensor beyond its timeout, as while the CAN interface is
down) is stale, not diverged, although the covariance grows past its bound by prediction alone: the
bound judges a filter that is fed. When samples come again the filter starts afresh (`reset()`, the
first pose fix sets the pose), as at start-up: what it predicted across the silence is no prior.

Out-of-order data: a sample older than the filter time by at most late_tolerance is applied at
the filter time (no predicting back); older ones are dropped and counted as rejected and late
(pose fixes: older than the ring buffer). Non-finite samples are rejected and counted; a
non-finite time raises NonFiniteError. A required sensor is stale when its newest sample's own
timestamp (for the pose: the time the fix refers to) is older than its timeout.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from filterpy.kalman import update as kalman_update
from scipy.stats import chi2

from vtrack.covariance_matching import matched_noise_scale
from vtrack.errors import NonFiniteError, VtrackError, require_positive
from vtrack.geometry import Pose2D, wrap_angle
from vtrack.trajectory import STANDARD_GRAVITY
from vtrack.vehicle import DEFAULT_VEHICLE

SENSORS = ("belts", "gyro", "accel", "ground_velocity", "pose")
"""Sensor names used in EstimatorConfig.required, EstimatorStatus.stale and .rejected."""

STATE = ("x", "y", "theta", "v_ox", "v_oy", "omega", "b_gyro", "b_ax", "b_ay", "g_x", "g_y")
_X, _Y, _TH, _VX, _VY, _W, _BG, _BAX, _BAY, _GX, _GY = range(len(STATE))
_N = len(STATE)

# Rows of the measurement matrix, one per scalar the sensors report, and each sensor's rows.
_ROWS = {"belts": (0, 1), "gyro": (2,), "ground_velocity": (3, 4), "pose": (5, 6, 7)}
_H_ALL = np.zeros((8, _N))
for _row, _col in ((0, _VX), (1, _W), (2, _W), (2, _BG), (3, _VX), (4, _VY), (5, _X), (6, _Y), (7, _TH)):
    _H_ALL[_row, _col] = 1.0
_ABSOLUTE = ("ground_velocity", "pose")  # sensors whose persistent rejection means the filter is lost


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Noise, gates, timeouts and thresholds of StateEstimator (SI units, 1 sigma).

    Defaults match the simulator's documented sensors (sim/sensors.py) with some margin.
    """

    gauge: float = DEFAULT_VEHICLE.gauge
    # Measurement noise.
    belt_speed_std: float = 0.1  # m/s, v_ox from the belts' mean: tracks slip, so loose
    belt_yaw_rate_std: float = 1.0  # rad/s, omega from the belts over the gauge: T' != gauge, looser
    gyro_std: float = 0.005  # rad/s per sample
    ground_velocity_std: float = 0.006  # m/s per axis at quality 100
    pose_position_std: float = 0.006  # m per axis
    pose_heading_std: float = 0.006  # rad
    # Process noise (random-walk intensities).
    accel_density: float = 3e-3  # m/s^2/sqrt(Hz), accelerometer white noise entering the velocities
    velocity_walk: float = 0.02  # m/s/sqrt(s), unmodelled with the accelerometer (vibration, lever arm)
    velocity_walk_no_accel: float = 0.7  # m/s/sqrt(s), without it (constant-velocity model)
    yaw_rate_walk: float = 3.0  # rad/s/sqrt(s), omega between gyro samples
    position_walk: float = 0.002  # m/sqrt(s), integration error of the pose
    heading_walk: float = 0.001  # rad/sqrt(s)
    gyro_bias_walk: float = 1e-4  # rad/s/sqrt(s)
    accel_bias_walk: float = 1e-3  # m/s^2/sqrt(s), body frame
    slope_walk: float = 0.01  # m/s^2/sqrt(s), world-frame gravity on the slope under the vehicle
    # Initial uncertainty (before the first pose fix the pose is unknown).
    initial_position_std: float = 10.0
    initial_heading_std: float = math.pi
    initial_velocity_std: float = 1.0
    initial_yaw_rate_std: float = 1.0
    initial_gyro_bias_std: float = 0.02
    initial_accel_bias_std: float = 0.2
    initial_slope_std: float = 2.0  # m/s^2: slopes up to ~12 degrees
    # Initial bias estimates (a calibration's standstill biases; the filter goes on tracking them).
    initial_gyro_bias: float = 0.0  # rad/s, yaw rate
    initial_accel_bias: tuple[float, float] = (0.0, 0.0)  # m/s^2, body x and y
    # Gating and health.
    gate_probability: float = 0.9999
    # Noise adaptation: each row's noise std grows up to noise_scale_max times the configured one,
    # following the innovations over noise_window samples (see the module docstring).
    noise_scale_max: float = 10.0
    noise_window: float = 20.0
    # Pose or ground-velocity samples in a row inconsistent even at noise_scale_max: the filter is lost.
    max_consecutive_rejections: int = 25
    converged_position_std: float = 0.05
    converged_heading_std: float = 0.05
    converged_velocity_std: float = 0.05
    diverged_position_std: float = 100.0
    diverged_velocity_std: float = 5.0
    # Timeouts (s) and which sensors must be alive.
    belts_timeout: float = 0.05
    gyro_timeout: float = 0.05
    accel_timeout: float = 0.05
    ground_velocity_timeout: float = 0.1
    pose_timeout: float = 0.25
    required: tuple[str, ...] = ("belts", "gyro", "ground_velocity", "pose")
    use_accel: bool = True
    # Plausibility envelope of the accelerometer (m/s^2). It drives the prediction as an input, so
    # it cannot be Mahalanobis-gated like a measurement; ImuAccel carries no CRC, and one corrupt
    # sample beyond what the drives can produce would otherwise derail the estimate.
    max_accel: float = 8.0
    # Timing.
    batch_window: float = 0.012  # s, samples this close share one predict + update
    late_tolerance: float = 0.02  # s, older samples than filter time - this are dropped (except pose)
    pose_history: float = 0.5  # s of past estimates kept for delayed pose fixes

    def __post_init__(self) -> None:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        require_positive("estimator parameter", {
            name: value for name, value in values.items()
            if isinstance(value, float | int) and not isinstance(value, bool)
            and name != "initial_gyro_bias"})
        biases = (self.initial_gyro_bias, *self.initial_accel_bias)
        if len(self.initial_accel_bias) != 2 or not all(math.isfinite(b) for b in biases):
            raise VtrackError(f"estimator initial biases must be finite (accel: x and y), got {biases!r}")
        if self.noise_scale_max < 1.0 or self.noise_window < 1.0:
            raise VtrackError(f"estimator noise_scale_max and noise_window must be >= 1, got "
                              f"{self.noise_scale_max!r} and {self.noise_window!r}")
        if not (0.0 < self.gate_probability < 1.0):
            raise VtrackError(f"estimator gate_probability must lie in (0, 1), got {self.gate_probability!r}")
        unknown = [name for name in self.required if name not in SENSORS]
        if unknown:
            raise VtrackError(f"unknown required sensor(s) {unknown}; valid: {', '.join(SENSORS)}")

    def timeout(self, sensor: str) -> float:
        """The timeout of a sensor by name (one of SENSORS)."""
        return float(getattr(self, f"{sensor}_timeout"))


@dataclass(frozen=True, slots=True)
class EstimatorStatus:
    """Health of the estimate.

    converged: pose and velocity have been seen and the pose, heading and velocity standard
    deviations are below their thresholds. stale: required sensors silent beyond their timeouts.
    rejected: samples refused per sensor (gate, non-finite, too late). late: of those, too late.
    diverged: non-finite state, covariance blown up, or an absolute sensor persistently inconsistent
    beyond its noise bound (sticky until reset); diverged_reason says which. noise_scale: per sensor,
    the factor its noise standard deviation is currently inflated by (largest row; 1: as configured).
    """

    converged: bool
    stale: tuple[str, ...]
    rejected: dict[str, int]
    diverged: bool
    late: dict[str, int] = field(default_factory=dict)
    diverged_reason: str = ""
    noise_scale: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Estimate:
    """The estimate at time t: pose (world), body velocity of the centre, latest belt speeds.

    covariance: 6x6 over (x, y, theta, v_ox, v_oy, omega) in that order.
    """

    t: float
    pose: Pose2D
    v_ox: float
    v_oy: float
    omega: float
    v_l: float
    v_r: float
    covariance: np.ndarray
    status: EstimatorStatus

    def velocity_covariance(self) -> tuple[float, float, float, float, float, float]:
        """The (v_ox, v_oy, omega) block as Motion.covariance takes it:
        (S_xx, S_xy, S_xw, S_yy, S_yw, S_ww)."""
        c = self.covariance
        return (float(c[3, 3]), float(c[3, 4]), float(c[3, 5]), float(c[4, 4]), float(c[4, 5]),
                float(c[5, 5]))


class _PlanarEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the crawler's motion model as predict_x (which also sets F and Q).

    u = (dt, ax, ay) with the mean measured specific force over the step, or (dt,) without it.
    """

    # Entries of the Jacobian F that depend on the state, in the order predict_x fills them.
    _POSE_ENTRIES = ((_X, _TH), (_X, _W), (_X, _VX), (_X, _VY), (_Y, _TH), (_Y, _W), (_Y, _VX), (_Y, _VY),
                     (_TH, _W))
    _ACCEL_ENTRIES = ((_VX, _TH), (_VX, _VY), (_VX, _W), (_VX, _BAX), (_VX, _GX), (_VX, _GY),
                      (_VY, _TH), (_VY, _VX), (_VY, _W), (_VY, _BAY), (_VY, _GX), (_VY, _GY))

    def __init__(self, q_accel: np.ndarray, q_no_accel: np.ndarray) -> None:
        super().__init__(dim_x=_N, dim_z=8)
        self._unit_q = {True: np.diag(q_accel), False: np.diag(q_no_accel)}
        self._q: dict[tuple[bool, float], np.ndarray] = {}  # Q per (accel, dt): dt is mostly the period
        self._eye = np.eye(_N)
        # Flat indices as intp arrays: put() with a list of indices converts it on every call.
        pose = [r * _N + c for r, c in self._POSE_ENTRIES]
        self._flat_pose = np.array(pose, dtype=np.intp)
        self._flat_all = np.array(pose + [r * _N + c for r, c in self._ACCEL_ENTRIES], dtype=np.intp)

    def predict(self, u: tuple[float, ...] = (0.0,)) -> None:  # type: ignore[override]
        """filterpy's EKF predict (predict_x, then P = F P F^T + Q) without saving x_prior and P_prior:
        nothing reads them, and the two copies were a tenth of the predict's cost."""
        self.predict_x(u)
        F = self.F
        self.P = F @ self.P @ F.T + self.Q

    def predict_x(self, u: tuple[float, ...] = (0.0,)) -> None:  # type: ignore[override]
        dt = u[0]
        px, py, th, vx, vy, w, bg, bax, bay, gx, gy = self.x.tolist()
        thm = th + 0.5 * w * dt  # heading at mid-step
        c, s = math.cos(thm), math.sin(thm)
        a = dt * (-vx * s - vy * c)
        b = dt * (vx * c - vy * s)
        entries = [a, 0.5 * dt * a, dt * c, -dt * s, b, 0.5 * dt * b, dt * s, dt * c, dt]
        F = self._eye.copy()
        accel = len(u) == 3
        if accel:
            ct, st = math.cos(th), math.sin(th)
            gbx, gby = ct * gx + st * gy, -st * gx + ct * gy  # world-frame slope force in the body frame
            fx = u[1] - bax - gbx + w * vy  # dv/dt = specific force - biases + Coriolis
            fy = u[2] - bay - gby - w * vx
            entries += [-dt * gby, dt * w, dt * vy, -dt, -dt * ct, -dt * st,
                        dt * gbx, -dt * w, -dt * vx, -dt, dt * st, -dt * ct]
            F.put(self._flat_all, entries)
            vx_new, vy_new = vx + dt * fx, vy + dt * fy
        else:
            F.put(self._flat_pose, entries)
            vx_new, vy_new = vx, vy
        self.x = np.array([px + dt * (vx * c - vy * s), py + dt * (vx * s + vy * c),
                           wrap_angle(th + dt * w), vx_new, vy_new, w, bg, bax, bay, gx, gy])
        self.F = F
        Q = self._q.get((accel, dt))
        if Q is None:
            if len(self._q) > 64:  # irregular steps (jitter, late samples): do not grow without bound
                self._q.clear()
            Q = self._q[(accel, dt)] = self._unit_q[accel] * dt
        self.Q = Q


class StateEstimator:
    """EKF over pose, body velocity and sensor biases; see the module docstring for the design."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        cfg = config or EstimatorConfig()
        self._config = cfg
        walks = [cfg.position_walk, cfg.position_walk, cfg.heading_walk, 0.0, 0.0, cfg.yaw_rate_walk,
                 cfg.gyro_bias_walk, cfg.accel_bias_walk, cfg.accel_bias_walk, cfg.slope_walk, cfg.slope_walk]
        q_accel = np.square(walks)
        q_accel[[_VX, _VY]] = cfg.accel_density**2 + cfg.velocity_walk**2
        q_no_accel = q_accel.copy()
        q_no_accel[[_VX, _VY]] = cfg.velocity_walk_no_accel**2
        self._ekf = _PlanarEkf(q_accel, q_no_accel)
        self._h_rows: dict[tuple[int, ...], np.ndarray] = {}  # H for each combination of rows seen
        self._diagonal: dict[int, np.ndarray] = {}  # flat indices of the diagonal of an m x m matrix
        self._gates = {name: float(chi2.ppf(cfg.gate_probability, len(rows))) for name, rows in _ROWS.items()}
        self._winsor = float(chi2.ppf(cfg.gate_probability, 1))  # y^2 beyond this many S_ii counts as this
        self._scale_max = cfg.noise_scale_max**2  # bound of the variance scale lambda
        self._alpha = 1.0 / cfg.noise_window
        self._r_belts = [cfg.belt_speed_std**2, cfg.belt_yaw_rate_std**2]
        self._timeouts = tuple((name, cfg.timeout(name)) for name in cfg.required)
        self._ground_required = "ground_velocity" in cfg.required  # else the belts count as velocity
        self.reset()

    @property
    def config(self) -> EstimatorConfig:
        return self._config

    @property
    def time(self) -> float | None:
        """The filter's time (None before any input)."""
        return self._t

    def reset(self, pose: Pose2D | None = None) -> None:
        """Forget everything; with `pose`, start from it as if a pose fix had just been accepted."""
        cfg, ekf = self._config, self._ekf
        ekf.x = np.zeros(_N)
        stds = [cfg.initial_position_std, cfg.initial_position_std, cfg.initial_heading_std,
                cfg.initial_velocity_std, cfg.initial_velocity_std, cfg.initial_yaw_rate_std,
                cfg.initial_gyro_bias_std, cfg.initial_accel_bias_std, cfg.initial_accel_bias_std,
                cfg.initial_slope_std, cfg.initial_slope_std]
        ekf.P = np.diag(np.square(stds))
        ekf.x[[_BG, _BAX, _BAY]] = (cfg.initial_gyro_bias, *cfg.initial_accel_bias)
        if pose is not None:
            values = (pose.x, pose.y, pose.theta)
            if not all(math.isfinite(v) for v in values):
                raise NonFiniteError(f"reset pose must be finite, got {pose!r}")
            ekf.x[[_X, _Y, _TH]] = values
            ekf.P[_X, _X] = ekf.P[_Y, _Y] = cfg.pose_position_std**2
            ekf.P[_TH, _TH] = cfg.pose_heading_std**2
        self._t: float | None = None
        self._t_origin: float | None = None
        self._pending: list[tuple[float, str, tuple[float, ...]]] = []
        self._last_seen: dict[str, float] = {}
        self._rejected = dict.fromkeys(SENSORS, 0)
        self._late = dict.fromkeys(SENSORS, 0)
        self._counts: tuple[dict[str, int], dict[str, int]] | None = None  # copies handed out; None: stale
        self._consecutive = dict.fromkeys(_ABSOLUTE, 0)
        self._seen_pose = pose is not None
        self._seen_velocity = False
        self._diverged = False
        self._diverged_reason = ""
        self._silent = False  # every required sensor silent beyond its timeout at the last estimate
        # Per measurement row: lambda's running estimate, and the variance's scale factor max(1, lambda).
        self._scale_mean = [1.0] * len(_H_ALL)
        self._scale = [1.0] * len(_H_ALL)
        self._noise: dict[str, float] | None = None  # noise_scale handed out; None: changed since
        self._belts = (0.0, 0.0)
        self._accel: tuple[float, float, float] | None = None  # (t, ax, ay) of the newest sample
        # Past estimates (t, x, y, theta) minus the corrections accumulated up to then; see _pose_at.
        self._history: deque[tuple[float, float, float, float]] = deque()
        self._correction = [0.0, 0.0, 0.0]

    # -- measurements --------------------------------------------------------------------------

    def belts(self, t: float, v_l: float, v_r: float) -> None:
        """Measured belt speeds (m/s, forward positive), LEFT first."""
        self._queue(t, "belts", (v_l, v_r))

    def gyro(self, t: float, rate_x: float, rate_y: float, rate_z: float) -> None:
        """Body rates (rad/s); the planar filter uses rate_z."""
        if not (math.isfinite(rate_x) and math.isfinite(rate_y)):
            self._reject("gyro")
            return
        self._queue(t, "gyro", (rate_z,))

    def accel(self, t: float, ax: float, ay: float, az: float) -> None:
        """Specific force (m/s^2, body frame, gravity included); the planar filter uses ax, ay."""
        bound = self._config.max_accel
        if not (abs(ax) <= bound and abs(ay) <= bound and abs(az - STANDARD_GRAVITY) <= bound):
            self._reject("accel")  # also catches NaN: every comparison with NaN is false
            return
        self._queue(t, "accel", (ax, ay))

    def ground_velocity(self, t: float, vx: float, vy: float, quality: float) -> None:
        """Body velocity of the centre over ground (m/s) with quality 0-100 %; quality 0 is skipped."""
        if not math.isfinite(quality) or quality < 0.0:
            self._reject("ground_velocity")
            return
        if quality == 0.0:
            return
        self._queue(t, "ground_velocity", (vx, vy, min(quality, 100.0)))

    def pose(self, t: float, x: float, y: float, theta: float) -> None:
        """A pose fix of the vehicle centre (world frame) that refers to time t (may be in the past)."""
        self._queue(t, "pose", (x, y, theta))

    def _reject(self, sensor: str, *, late: bool = False) -> None:
        self._rejected[sensor] += 1
        self._counts = None
        if late:
            self._late[sensor] += 1

    def _queue(self, t: float, sensor: str, values: tuple[float, ...]) -> None:
        if not math.isfinite(t):
            raise NonFiniteError(f"{sensor} sample time must be finite, got {t!r}")
        if not math.isfinite(sum(values)):  # NaN and inf propagate through the sum
            self._reject(sensor)
            return
        if self._t is None:
            self._t = self._t_origin = t
        if sensor == "pose":
            oldest = self._history[0][0] if self._history else self._t
            if t < oldest and self._seen_pose:
                self._reject(sensor, late=True)
                return
        elif t < self._t - self._config.late_tolerance:
            self._reject(sensor, late=True)
            return
        # Alive = the sensor delivered a usable sample; its own timestamp says when.
        if t > self._last_seen.get(sensor, -math.inf):
            self._last_seen[sensor] = t
        # Applied no earlier than the filter time (no predicting back); the pose keeps its own t.
        self._pending.append((max(t, self._t), sensor, (*values, t)))

    # -- estimate ------------------------------------------------------------------------------

    def estimate(self, t: float) -> Estimate:
        """Fuse everything queued up to t, predict to t and report (never predicts backwards)."""
        if not math.isfinite(t):
            raise NonFiniteError(f"estimate time must be finite, got {t!r}")
        if self._silent and self._pending:  # the crawler talks again after a silence: start afresh
            pending = self._pending
            self.reset()
            self._pending = pending
        if self._t is None:
            self._t = self._t_origin = t
        self._process(t)
        return self._report(max(t, self._t))

    def _process(self, t: float) -> None:
        pending = self._pending
        pending.sort()  # by application time (ties: any order)
        window = self._config.batch_window
        i, n = 0, len(pending)
        while i < n and pending[i][0] <= t:
            t_end = min(pending[i][0] + window, t)
            j = i
            while j < n and pending[j][0] <= t_end:
                j += 1
            self._step(t_end, pending[i:j])
            i = j
        del pending[:i]
        if self._t is not None and t > self._t:
            self._step(t, [])

    def _step(self, t_end: float, batch: list[tuple[float, str, tuple[float, ...]]]) -> None:
        """One predict to t_end (with this batch's accelerometer samples) and one stacked update."""
        groups: dict[str, list[tuple[float, ...]]] = {}
        for _, sensor, values in batch:
            groups.setdefault(sensor, []).append(values)
        accel = groups.pop("accel", None)
        if accel:
            self._accel = (max(v[2] for v in accel), sum(v[0] for v in accel) / len(accel),
                           sum(v[1] for v in accel) / len(accel))
        assert self._t is not None
        dt = t_end - self._t
        if dt > 0.0:
            u: tuple[float, ...] = (dt,)
            cfg = self._config
            if cfg.use_accel and self._accel is not None and t_end - self._accel[0] <= cfg.accel_timeout:
                u = (dt, self._accel[1], self._accel[2])
            self._ekf.predict(u)
            self._t = t_end
        if groups:
            self._update(groups)
        self._record()

    def _update(self, groups: dict[str, list[tuple[float, ...]]]) -> None:
        cfg, ekf = self._config, self._ekf
        x = ekf.x.tolist()  # Python floats: numpy scalars are slow in this bookkeeping
        sensors: list[str] = []
        rows: list[int] = []
        innovation: list[float] = []
        variance: list[float] = []
        for sensor, samples in groups.items():
            n = len(samples)
            if sensor == "belts":
                self._belts = (samples[-1][0], samples[-1][1])
                v = w = 0.0
                for s in samples:
                    v += s[0] + s[1]
                    w += s[1] - s[0]
                innovation += [v / (2 * n) - x[_VX], w / (n * cfg.gauge) - x[_W]]
                variance += self._r_belts  # slip is systematic: averaging does not help
            elif sensor == "gyro":
                rate = 0.0
                for s in samples:
                    rate += s[0]
                innovation.append(rate / n - x[_W] - x[_BG])
                variance.append(cfg.gyro_std**2 / n)
            elif sensor == "ground_velocity":
                total = vx = vy = 0.0
                for s in samples:  # inverse-variance weights from the quality
                    weight = s[2] * 0.01
                    total += weight
                    vx += weight * s[0]
                    vy += weight * s[1]
                innovation += [vx / total - x[_VX], vy / total - x[_VY]]
                variance += [cfg.ground_velocity_std**2 / total] * 2
            elif not self._seen_pose:
                self._initialise_pose(samples[-1])
                continue
            else:  # pose: compared with the estimate at the time it refers to
                ex = ey = eth = 0.0
                for s in samples:
                    px, py, pth = self._pose_at(s[3])
                    ex, ey, eth = ex + s[0] - px, ey + s[1] - py, eth + wrap_angle(s[2] - pth)
                innovation += [ex / n, ey / n, eth / n]
                variance += [cfg.pose_position_std**2 / n] * 2 + [cfg.pose_heading_std**2 / n]
            sensors.append(sensor)
            rows += _ROWS[sensor]
        key = tuple(rows)
        H = self._h_rows.get(key)
        if H is None:
            H = self._h_rows[key] = _H_ALL[rows]
        y = np.array(innovation)
        scale = self._scale
        nominal = variance
        variance = [v * scale[row] for v, row in zip(nominal, rows, strict=True)]
        R = self._diag(variance)
        S = H @ ekf.P @ H.T + R
        S_list = S.tolist()  # Python floats for the small gating blocks
        keep: list[int] = []
        start = 0
        for sensor in sensors:
            size = len(_ROWS[sensor])
            if _mahalanobis2(innovation, S_list, start, size) <= self._gates[sensor]:
                keep += range(start, start + size)
                self._accepted(sensor)
            else:
                self._reject(sensor)
                if sensor in self._consecutive:
                    self._inconsistent(sensor, innovation, S_list, nominal, rows, start, size)
            start += size
        self._adapt(innovation, S_list, nominal, variance, rows)
        if not keep:
            return
        if len(keep) < len(rows):
            H, y, R = H[keep], y[keep], self._diag([variance[i] for i in keep])
        prior_x = ekf.x
        x_new, P_new = kalman_update(prior_x, ekf.P, H @ prior_x + y, R, H)
        # A NaN or inf in the gain reaches both; x_new = x + K y alone would miss K = inf with y = 0.
        if not math.isfinite(float(np.dot(x_new, P_new.diagonal()))):
            self._diverged = True  # keep the prior: never NaN in the state
            self._diverged_reason = self._diverged_reason or "non-finite update"
            return
        corr = self._correction
        px, py, pth = x_new[:3].tolist()
        corr[0] += px - x[_X]
        corr[1] += py - x[_Y]
        corr[2] += wrap_angle(pth - x[_TH])
        x_new[_TH] = wrap_angle(pth)
        ekf.x, ekf.P = x_new, P_new

    def _inconsistent(self, sensor: str, y: list[float], S: list[list[float]], nominal: list[float],
                      rows: list[int], start: int, size: int) -> None:
        """A rejected absolute sensor: is it inconsistent even at the noise bound? Then count it as lost."""
        block = range(start, start + size)
        bound = [[S[i][j] + (i == j) * (self._scale_max - self._scale[rows[i]]) * nominal[i] for j in block]
                 for i in block]
        if _mahalanobis2(y[start:start + size], bound, 0, size) <= self._gates[sensor]:
            self._consecutive[sensor] = 0  # consistent within the bound: the noise is only larger
            return
        self._consecutive[sensor] += 1
        if self._consecutive[sensor] >= self._config.max_consecutive_rejections and not self._diverged:
            self._diverged = True
            self._diverged_reason = (
                f"{self._consecutive[sensor]} {sensor} samples in a row inconsistent with the estimate "
                f"even at {self._config.noise_scale_max:g}x their configured noise")

    def _adapt(self, y: list[float], S: list[list[float]], nominal: list[float], variance: list[float],
               rows: list[int]) -> None:
        """Covariance matching of each row's noise scale lambda (module docstring, "Noise ...";
        vtrack.covariance_matching)."""
        scale, mean, alpha = self._scale, self._scale_mean, self._alpha
        winsor, top = self._winsor, self._scale_max
        changed = False
        for i, row in enumerate(rows):
            s = S[i][i]
            lam = mean[row] = matched_noise_scale(mean[row], y[i], s, s - variance[i], variance[i],
                                                  nominal[i], alpha, winsor, top)
            new = max(lam, 1.0)
            if new != scale[row]:
                scale[row] = new
                changed = True
        if changed:  # a sensor at its configured noise keeps scale 1: noise_scale is then not rebuilt
            self._noise = None

    def _diag(self, values: list[float]) -> np.ndarray:
        """np.diag(values), without converting through a Python list of lists (a hot path)."""
        m = len(values)
        index = self._diagonal.get(m)
        if index is None:
            index = self._diagonal[m] = np.arange(0, m * m, m + 1)
        out = np.zeros((m, m))
        out.put(index, values)
        return out

    def _initialise_pose(self, fix: tuple[float, ...]) -> None:
        """The first pose fix sets the pose: fix + motion since, with the fix's uncertainty.

        Before it the heading was unknown, and through the accelerometer's world-frame slope term
        an EKF can talk itself into a wrong heading it believes; so the slope states restart too.
        """
        cfg, ekf = self._config, self._ekf
        x = ekf.x.copy()
        then = self._pose_at(fix[3])
        x[_X] += fix[0] - then[0]
        x[_Y] += fix[1] - then[1]
        x[_TH] = wrap_angle(x[_TH] + wrap_angle(fix[2] - then[2]))
        x[[_GX, _GY]] = 0.0
        P = ekf.P.copy()
        reset = [_X, _Y, _TH, _GX, _GY]
        P[reset, :] = 0.0
        P[:, reset] = 0.0
        P[reset, reset] = [cfg.pose_position_std**2, cfg.pose_position_std**2, cfg.pose_heading_std**2,
                           cfg.initial_slope_std**2, cfg.initial_slope_std**2]
        for i, j in enumerate((_X, _Y, _TH)):
            self._correction[i] += x[j] - ekf.x[j]
        ekf.x, ekf.P = x, P
        self._accepted("pose")

    def _accepted(self, sensor: str) -> None:
        if sensor in self._consecutive:
            self._consecutive[sensor] = 0
        if sensor == "pose":
            self._seen_pose = True
        elif sensor == "ground_velocity" or (sensor == "belts" and not self._ground_required):
            self._seen_velocity = True

    def _record(self) -> None:
        """Append the current estimate to the pose history (minus the corrections so far)."""
        assert self._t is not None
        corr, history = self._correction, self._history
        px, py, pth = self._ekf.x[:3].tolist()  # Python floats: numpy scalars are slow in _pose_at
        history.append((self._t, px - corr[0], py - corr[1], pth - corr[2]))
        horizon = self._t - self._config.pose_history
        while len(history) > 2 and history[1][0] <= horizon:
            history.popleft()

    def _pose_at(self, t: float) -> tuple[float, float, float]:
        """What the filter now believes the pose was at t: the estimate then plus every correction since.

        Linear interpolation in the history; before it (only for the very first fix) its oldest entry.
        """
        history, corr = self._history, self._correction
        if not history or t >= history[-1][0]:
            x = self._ekf.x
            return x[_X], x[_Y], x[_TH]
        later = history[-1]
        for earlier in reversed(history):
            if earlier[0] <= t:
                break
            later = earlier
        else:
            earlier = history[0]
        span = later[0] - earlier[0]
        f = 0.0 if span <= 0.0 else (t - earlier[0]) / span
        return (earlier[1] + f * (later[1] - earlier[1]) + corr[0],
                earlier[2] + f * (later[2] - earlier[2]) + corr[1],
                earlier[3] + f * wrap_angle(later[3] - earlier[3]) + corr[2])

    # -- report --------------------------------------------------------------------------------

    def _report(self, t: float) -> Estimate:
        cfg, ekf = self._config, self._ekf
        P = ekf.P
        x = ekf.x.tolist()
        d = P.diagonal().tolist()
        position_var, velocity_var = max(d[_X], d[_Y]), max(d[_VX], d[_VY])
        finite = math.isfinite(sum(x) + float(P.sum()))
        origin = self._t_origin if self._t_origin is not None else t
        last_seen = self._last_seen
        stale = tuple(name for name, timeout in self._timeouts if t - last_seen.get(name, origin) > timeout)
        # The covariance grows without bound when nothing is measured: while every required sensor is
        # silent that is no divergence but a crawler that does not talk (stale; not converged).
        fed = len(stale) < len(self._timeouts)
        self._silent = not fed
        blown = fed and (position_var > cfg.diverged_position_std**2
                         or velocity_var > cfg.diverged_velocity_std**2)
        if (not finite or blown) and not self._diverged:
            self._diverged = True
            self._diverged_reason = "non-finite state" if not finite else "covariance beyond its bound"
        converged = bool(self._seen_pose and self._seen_velocity and not self._diverged
                         and position_var <= cfg.converged_position_std**2
                         and d[_TH] <= cfg.converged_heading_std**2
                         and velocity_var <= cfg.converged_velocity_std**2)
        counts = self._counts
        if counts is None:  # copied only when a count changed: an estimate never aliases the live counters
            counts = self._counts = (dict(self._rejected), dict(self._late))
        noise = self._noise
        if noise is None:
            scale = self._scale
            noise = self._noise = {name: math.sqrt(max(scale[r] for r in rows))
                                   for name, rows in _ROWS.items()}
        status = EstimatorStatus(converged, stale, counts[0], self._diverged, counts[1],
                                 self._diverged_reason, noise)
        if not finite:  # unreachable in practice (updates are reverted), but never hand NaN out
            return Estimate(t, Pose2D(0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self._belts[0], self._belts[1],
                            np.full((6, 6), np.inf), status)
        px, py, th, vx, vy, w = x[:6]
        return Estimate(t, Pose2D(px, py, wrap_angle(th)), vx, vy, w, self._belts[0], self._belts[1],
                        P[:6, :6].copy(), status)


def _mahalanobis2(y: list[float], S: list[list[float]], start: int, size: int) -> float:
    """y_b^T S_bb^-1 y_b for one sensor's block b = start:start+size (closed form below 3 rows)."""
    if size == 1:
        v = y[start]
        return v * v / S[start][start]
    if size == 2:
        i, j = start, start + 1
        a, b, c = S[i][i], S[i][j], S[j][j]
        u, v = y[i], y[j]
        det = a * c - b * b
        return math.inf if det <= 0.0 else (c * u * u - 2.0 * b * u * v + a * v * v) / det
    block = slice(start, start + size)
    yb = np.array(y[block])
    try:
        return float(yb @ np.linalg.solve(np.array([row[block] for row in S[block]]), yb))
    except np.linalg.LinAlgError:
        return math.inf
