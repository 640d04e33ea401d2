"""StateEstimator: consistency (NEES), delayed poses without lag, gating, staleness, divergence, bad input,
noise larger than configured (the simulator's sensors at 1x, 2x, 4x) and genuine sensor faults."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.stats import chi2

from harness.conditions import Condition
from sim import physics as ph
from sim.sensors import SensorNoise, Sensors
from vtrack.errors import NonFiniteError, VtrackError
from vtrack.estimation import EstimatorConfig, EstimatorStatus, StateEstimator, _PlanarEkf
from vtrack.geometry import Pose2D, rotate_inverse

PERIOD = 0.01
GRAVITY = 9.80665

# The synthetic sensors' noise (the simulator's defaults, sim/sensors.py) and a filter told exactly that.
GYRO_STD, ACCEL_STD, GROUND_STD, POSE_STD = 0.0037, 0.032, 0.005, 0.005
GYRO_BIAS, ACCEL_BIAS = 0.002, (0.03, -0.02)
MATCHED = EstimatorConfig(
    gyro_std=GYRO_STD, ground_velocity_std=GROUND_STD, pose_position_std=POSE_STD, pose_heading_std=POSE_STD,
    accel_density=ACCEL_STD / math.sqrt(200.0), velocity_walk=0.002, yaw_rate_walk=2.0,
    position_walk=0.0002, heading_walk=0.002, gyro_bias_walk=2e-5, accel_bias_walk=2e-4,
)


def body_velocity(t: float) -> tuple[float, float, float, float, float]:
    """(v_ox, v_oy, omega, dv_ox/dt, dv_oy/dt) of a weaving, sideslipping drive (exact kinematics)."""
    return (0.3 + 0.05 * math.sin(0.3 * t), 0.02 * math.sin(0.5 * t), 0.5 * math.sin(0.4 * t),
            0.015 * math.cos(0.3 * t), 0.01 * math.cos(0.5 * t))


@dataclass
class Cycle:
    t: float
    error: np.ndarray  # estimate minus truth: x, y, theta, v_ox, v_oy, omega
    covariance: np.ndarray
    status: EstimatorStatus


@dataclass
class Truth:
    """Poses of the vehicle centre on a 1 ms grid, integrated with the midpoint rule."""

    step: float
    poses: np.ndarray

    @classmethod
    def integrate(cls, seconds: float, step: float = 0.001) -> Truth:
        n = round(seconds / step) + 1
        poses = np.zeros((n, 3))
        x = y = th = 0.0
        for i in range(1, n):
            vx, vy, w, _, _ = body_velocity((i - 0.5) * step)
            mid = th + 0.5 * step * w
            x += step * (vx * math.cos(mid) - vy * math.sin(mid))
            y += step * (vx * math.sin(mid) + vy * math.cos(mid))
            th += step * w
            poses[i] = (x, y, th)
        return cls(step, poses)

    def at(self, t: float) -> np.ndarray:
        return self.poses[round(t / self.step)]


def simulate(estimator: StateEstimator, truth: Truth, seconds: float, seed: int, *,
             latency: float = 0.04, pose_time_shift: float = 0.0, slope: float = 0.0,
             start: float = 0.0, silent: str | None = None, pose_offset: float = 0.0) -> list[Cycle]:
    """Feed the contract's sensor streams (100/200/200/50/20 Hz) for `seconds` from `start`.

    Pose fixes describe the state `latency` s before their arrival and are passed with time
    (arrival - latency + pose_time_shift). With `slope` (rad) the ground falls towards world -y,
    so the accelerometer sees g sin(slope) rotated into the body frame. The `silent` sensor sends
    nothing; `pose_offset` (m) shifts every fix in x. Returns every 10 ms cycle's estimate error,
    covariance and status.
    """
    rng = np.random.default_rng(seed)
    feed = {name: getattr(estimator, name) for name in ("gyro", "accel", "belts", "ground_velocity", "pose")}
    if silent is not None:
        feed[silent] = lambda *args: None
    out = []
    g_slope = GRAVITY * math.sin(slope)
    first, last = round(start * 200), round((start + seconds) * 200)
    for k in range(first, last):
        t = (k + 1) / 200.0
        vx, vy, w, ax, ay = body_velocity(t)
        th = truth.at(t)[2]
        feed["gyro"](t, 0.0, 0.0, w + GYRO_BIAS + rng.normal(0.0, GYRO_STD))
        fx = ax - w * vy + ACCEL_BIAS[0] + g_slope * math.sin(th)  # specific force at the centre
        fy = ay + w * vx + ACCEL_BIAS[1] + g_slope * math.cos(th)
        feed["accel"](t, fx + rng.normal(0.0, ACCEL_STD), fy + rng.normal(0.0, ACCEL_STD), GRAVITY)
        if k % 2 == 1:
            tread = 0.4  # the belts of a slipping robot: T' > gauge, so the belt yaw rate is off by 60 %
            feed["belts"](t, vx - w * tread / 2 + rng.normal(0.0, 0.002),
                          vx + w * tread / 2 + rng.normal(0.0, 0.002))
        if k % 4 == 3:
            feed["ground_velocity"](t, vx + rng.normal(0.0, GROUND_STD), vy + rng.normal(0.0, GROUND_STD),
                                    100.0)
        if k % 10 == 9 and t >= latency:
            px, py, pth = truth.at(t - latency)
            feed["pose"](t - latency + pose_time_shift, px + pose_offset + rng.normal(0.0, POSE_STD),
                           py + rng.normal(0.0, POSE_STD), pth + rng.normal(0.0, POSE_STD))
        if k % 2 == 1:
            e = estimator.estimate(t)
            p = truth.at(t)
            error = np.array([e.pose.x - p[0], e.pose.y - p[1], math.remainder(e.pose.theta - p[2], math.tau),
                              e.v_ox - vx, e.v_oy - vy, e.omega - w])
            out.append(Cycle(t, error, e.covariance, e.status))
    return out


@pytest.fixture(scope="module")
def truth() -> Truth:
    return Truth.integrate(21.0)


def test_filter_is_consistent_nees_within_chi_square_bounds(truth: Truth) -> None:
    """Monte Carlo NEES over (x, y, theta, v_ox, v_oy, omega): M runs with known noise, averaged per step.

    The belts' loose pseudo-measurement is deliberately pessimistic (slip is systematic), so the
    filter may be slightly conservative; it must never be overconfident.
    """
    runs, n = 10, 6
    nees = np.array([[c.error @ np.linalg.solve(c.covariance, c.error)
                      for c in simulate(StateEstimator(MATCHED), truth, 10.0, seed)]
                     for seed in range(runs)])[:, 100:]  # from 1 s on: converged
    low, high = chi2.ppf([0.025, 0.975], runs * n) / runs
    mean = nees.mean(axis=0)
    inside = np.mean((mean >= low) & (mean <= high))
    assert low <= mean.mean() <= high
    assert inside >= 0.8
    assert np.mean(mean > high) < 0.05  # overconfident no more often than chance


def test_delayed_noisy_poses_leave_no_lag_bias(truth: Truth) -> None:
    """Poses 40 ms late at ~0.3 m/s: ignoring the delay would put the estimate ~12 mm behind."""

    def along_track_error(pose_time_shift: float) -> float:
        estimator = StateEstimator(MATCHED)
        errors = []
        for c in simulate(estimator, truth, 20.0, seed=3, pose_time_shift=pose_time_shift)[200:]:
            ex, _ = rotate_inverse(truth.at(c.t)[2], c.error[0], c.error[1])
            errors.append(ex)
        return float(np.mean(errors))

    assert abs(along_track_error(0.0)) < 0.001
    assert along_track_error(0.04) < -0.004  # the fix stamped with its arrival time: the estimate lags


def test_slope_gravity_is_estimated_while_turning(truth: Truth) -> None:
    """On a 10 degree slope the accelerometer sees 1.7 m/s^2 of gravity turning with the heading."""
    errors = np.array([c.error for c in simulate(StateEstimator(MATCHED), truth, 20.0, seed=5,
                                                 slope=math.radians(10.0))[500:]])
    rms = np.sqrt(np.mean(errors**2, axis=0))
    assert rms[3] < 0.004 and rms[4] < 0.004  # body velocity within the ground-speed sensor's noise


def _converged_estimator(truth: Truth, seconds: float = 3.0) -> StateEstimator:
    estimator = StateEstimator(MATCHED)
    simulate(estimator, truth, seconds, seed=1)
    assert estimator.estimate(seconds).status.converged
    return estimator


def test_injected_outliers_are_rejected_and_counted(truth: Truth) -> None:
    estimator = _converged_estimator(truth)
    before = estimator.estimate(3.0)
    p = truth.at(3.0 - 0.04)
    estimator.pose(3.0 - 0.04, p[0] + 1.0, p[1], p[2])  # a 1 m jump
    estimator.ground_velocity(3.0, 1.5, 0.4, 100.0)  # 1.2 m/s off
    after = estimator.estimate(3.0)
    assert after.status.rejected["pose"] == 1 and after.status.rejected["ground_velocity"] == 1
    assert math.hypot(after.pose.x - before.pose.x, after.pose.y - before.pose.y) < 0.002
    assert abs(after.v_ox - before.v_ox) < 0.005
    assert not after.status.diverged


def test_an_implausible_accelerometer_sample_is_dropped_not_integrated(truth: Truth) -> None:
    """The accelerometer is a process input (not gateable like a measurement) and ImuAccel has no CRC:
    a corrupt sample beyond the plausibility envelope must not reach the velocities."""
    estimator = _converged_estimator(truth)
    before = estimator.estimate(3.0)
    estimator.accel(3.001, 300.0, -250.0, GRAVITY)  # a bit-flipped frame
    estimator.accel(3.002, 0.0, 0.0, GRAVITY + 40.0)
    after = estimator.estimate(3.01)
    assert after.status.rejected["accel"] == 2
    assert abs(after.v_ox - before.v_ox) < 0.02 and abs(after.v_oy - before.v_oy) < 0.02
    assert not after.status.diverged


@pytest.mark.parametrize(("sensor", "timeout"),
                         [("belts", 0.05), ("gyro", 0.05), ("ground_velocity", 0.1), ("pose", 0.25)])
def test_a_silenced_sensor_is_reported_stale_after_its_timeout(truth: Truth, sensor: str, timeout: float
                                                               ) -> None:
    """Stale once the newest sample's own time (for the pose: the time the fix refers to) is older
    than the timeout; only that sensor."""
    estimator = _converged_estimator(truth)
    last = 3.0 - 0.04 if sensor == "pose" else 3.0
    ages = []
    for c in simulate(estimator, truth, 0.4, seed=2, start=3.0, silent=sensor):
        if abs(c.t - last - timeout) < 1e-6:
            continue  # exactly at the timeout: either answer is right
        assert c.status.stale == ((sensor,) if c.t - last > timeout else ()), (c.t, c.status.stale)
        ages.append(c.t - last)
    assert max(ages) > timeout  # the run went past the timeout


def test_never_seen_sensors_are_stale_after_their_timeout_from_the_start() -> None:
    estimator = StateEstimator()
    estimator.belts(1.0, 0.0, 0.0)  # the estimator starts at its first input
    assert estimator.estimate(1.04).status.stale == ()
    assert estimator.estimate(1.06).status.stale == ("belts", "gyro")
    assert estimator.estimate(1.3).status.stale == ("belts", "gyro", "ground_velocity", "pose")


def test_not_converged_until_pose_and_velocity_are_seen(truth: Truth) -> None:
    estimator = StateEstimator(MATCHED)
    simulate(estimator, truth, 2.0, seed=4, silent="pose")
    status = estimator.estimate(2.0).status
    assert not status.converged and not status.diverged  # the pose is unknown
    simulate(estimator, truth, 2.0, seed=4, start=2.0)
    assert estimator.estimate(4.0).status.converged
    fresh = StateEstimator(MATCHED)
    simulate(fresh, truth, 2.0, seed=4, silent="ground_velocity")
    assert not fresh.estimate(2.0).status.converged  # belts alone do not measure the slip velocity


def test_a_kidnapped_vehicle_is_reported_diverged_and_reset_recovers(truth: Truth) -> None:
    estimator = _converged_estimator(truth)
    # The localiser now puts the vehicle 3 m away, consistently: every fix is gated out.
    cycles = simulate(estimator, truth, 2.0, seed=7, start=3.0, pose_offset=3.0)
    diverged_at = next(c.t for c in cycles if c.status.diverged)
    assert cycles[-1].status.rejected["pose"] >= 25
    assert diverged_at == pytest.approx(3.0 + 25 * 0.05, abs=0.06)  # after 25 rejections in a row
    estimator.reset(Pose2D(*truth.at(5.0)))
    status = estimator.estimate(5.0).status
    assert not status.diverged and status.rejected["pose"] == 0


def test_a_covariance_blow_up_is_reported_diverged(truth: Truth) -> None:
    config = EstimatorConfig(diverged_position_std=0.1, required=("belts", "gyro"))
    estimator = StateEstimator(config)
    estimator.reset(Pose2D(0.0, 0.0, 0.0))
    statuses = [c.status.diverged for c in simulate(estimator, truth, 10.0, seed=6, silent="pose")]
    assert not statuses[0] and statuses[-1]  # dead reckoning without fixes: position std grows past 0.1 m


def test_a_silent_crawler_is_stale_not_diverged_and_its_return_starts_the_filter_afresh(truth: Truth) -> None:
    """The CAN interface down (issue 21): nothing arrives, the covariance grows past its bound by
    prediction alone. That is a silent crawler (stale, not converged), not a lost filter; when the
    frames come back the filter starts again from the first pose fix and converges."""
    config = dataclasses.replace(MATCHED, diverged_velocity_std=2.0)
    estimator = StateEstimator(config)
    simulate(estimator, truth, 3.0, seed=1)
    silence = [estimator.estimate(3.0 + 0.01 * k) for k in range(1, 1501)]  # 15 s, nothing fed
    assert silence[-1].covariance[3, 3] > config.diverged_velocity_std**2  # past the bound
    assert not any(e.status.diverged for e in silence)
    assert set(silence[-1].status.stale) == set(config.required) and not silence[-1].status.converged
    back = simulate(estimator, truth, 2.0, seed=12, start=18.0)
    assert not any(c.status.diverged for c in back)
    assert back[-1].status.converged and not back[-1].status.stale
    assert math.hypot(*back[-1].error[:2]) < 0.02


def test_quality_zero_is_skipped_and_lower_quality_weighs_less(truth: Truth) -> None:
    estimator = _converged_estimator(truth)
    before = estimator.estimate(3.0)
    estimator.ground_velocity(3.0, 0.0, 0.0, 0.0)  # a dropout: no data, not an outlier
    after = estimator.estimate(3.0)
    assert after.v_ox == before.v_ox and after.status.rejected == before.status.rejected
    low, high = _converged_estimator(truth), _converged_estimator(truth)
    low.ground_velocity(3.0, before.v_ox + 0.01, before.v_oy, 20.0)
    high.ground_velocity(3.0, before.v_ox + 0.01, before.v_oy, 100.0)
    assert 0.0 < low.estimate(3.0).v_ox - before.v_ox < high.estimate(3.0).v_ox - before.v_ox


def test_non_finite_samples_are_rejected_and_the_state_stays_finite(truth: Truth) -> None:
    estimator = _converged_estimator(truth)
    estimator.gyro(3.0, 0.0, 0.0, math.nan)
    estimator.accel(3.0, math.inf, 0.0, GRAVITY)
    estimator.belts(3.0, math.nan, 0.3)
    estimator.ground_velocity(3.0, 0.3, 0.0, math.nan)
    estimator.pose(3.0, math.inf, 0.0, 0.0)
    e = estimator.estimate(3.01)
    assert all(e.status.rejected[name] == 1 for name in ("gyro", "accel", "belts", "ground_velocity", "pose"))
    assert np.all(np.isfinite(e.covariance)) and math.isfinite(e.pose.x + e.v_ox + e.omega)
    with pytest.raises(NonFiniteError):
        estimator.gyro(math.nan, 0.0, 0.0, 0.1)
    with pytest.raises(NonFiniteError):
        estimator.estimate(math.inf)


def test_late_samples_are_applied_or_dropped(truth: Truth) -> None:
    estimator = _converged_estimator(truth)
    vx, vy, *_ = body_velocity(3.0)
    estimator.ground_velocity(3.0 - 0.015, vx, vy, 100.0)  # within late_tolerance: applied
    estimator.ground_velocity(3.0 - 0.05, vx, vy, 100.0)  # too old: dropped and counted
    status = estimator.estimate(3.01).status
    assert status.late["ground_velocity"] == 1 and status.rejected["ground_velocity"] == 1


def test_motion_model_jacobian_matches_finite_differences() -> None:
    q = np.zeros(11)
    state = np.array([1.0, -2.0, 0.7, 0.3, -0.02, 0.4, 0.001, 0.03, -0.02, 0.5, -1.2])
    for u in ((0.01,), (0.01, 0.05, 0.12)):
        ekf = _PlanarEkf(q, q)
        ekf.x = state.copy()
        ekf.predict_x(u)
        analytic = ekf.F.copy()
        numeric = np.zeros((11, 11))
        for j in range(11):
            columns = []
            for sign in (1.0, -1.0):
                ekf.x = state.copy()
                ekf.x[j] += sign * 1e-6
                ekf.predict_x(u)
                columns.append(ekf.x.copy())
            numeric[:, j] = (columns[0] - columns[1]) / 2e-6
        assert analytic == pytest.approx(numeric, abs=1e-8)


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(VtrackError, match="pose_timeout"):
        EstimatorConfig(pose_timeout=0.0)
    with pytest.raises(VtrackError, match="unknown required sensor"):
        EstimatorConfig(required=("belts", "lidar"))
    with pytest.raises(VtrackError, match="gate_probability"):
        EstimatorConfig(gate_probability=1.0)
    with pytest.raises(VtrackError, match="noise_scale_max"):
        EstimatorConfig(noise_scale_max=0.5)


# -- noise larger than configured, and genuine faults, with the simulator's sensors ------------------

PoseFault = Callable[[float, float, float, float], tuple[float, float, float]]


def suite_noise(scale: float, latency: float = 0.04) -> SensorNoise:
    """The robust suite's sensor noise at `scale` times the simulator's defaults (harness.conditions)."""
    return Condition("test", "figure-eight", noise_scale=scale, pose_latency_s=latency).sim_config(0).noise


def drive_sim_sensors(estimator: StateEstimator, truth: Truth, seconds: float, noise: SensorNoise, seed: int,
                      *, pose_fault: PoseFault | None = None, velocity_sign: float = 1.0) -> list[Cycle]:
    """sim.sensors' messages of the weaving drive at the contract's rates, as the service feeds them.

    The service assumes the localiser's default 40 ms latency whatever `noise.pose_latency` is;
    `pose_fault(t, x, y, theta)` replaces each fix's values, `velocity_sign` multiplies the ground speed.
    """
    estimator.reset(Pose2D(0.0, 0.0, 0.0))  # the pose known at the start, as after a standstill at a fix
    sensors = Sensors(noise, np.random.default_rng(seed), ticks_per_metre=20000.0, slope_rad=0.0)
    state = np.zeros(ph.N_STATE)
    cycles = []
    for k in range(round(seconds * 200)):
        t = (k + 1) / 200.0
        vx, vy, w, ax, ay = body_velocity(t)
        state[[ph.X, ph.Y, ph.TH]] = truth.at(t)
        state[[ph.VX, ph.VY, ph.WZ, ph.AX, ph.AY]] = vx, vy, w, ax - w * vy, ay + w * vx
        state[[ph.VBL, ph.VBR]] = vx - 0.2 * w, vx + 0.2 * w  # T' = 0.4 m
        g, a = sensors.gyro(state, 200.0), sensors.accel(state, 200.0)
        estimator.gyro(t, g.rate_x, g.rate_y, g.rate_z)
        estimator.accel(t, a.accel_x, a.accel_y, a.accel_z)
        if k % 2 == 1:
            b = sensors.track_speeds(state)
            estimator.belts(t, b.left_speed, b.right_speed)
        if k % 4 == 3:
            v = sensors.ground_velocity(state)
            estimator.ground_velocity(t, velocity_sign * v.vx, velocity_sign * v.vy, v.quality)
        if k % 10 == 9 and t >= 0.1:
            then = state.copy()
            then[[ph.X, ph.Y, ph.TH]] = truth.at(t - noise.pose_latency)
            p = sensors.pose(then)
            fix = (p.x, p.y, p.theta) if pose_fault is None else pose_fault(t, p.x, p.y, p.theta)
            estimator.pose(t - 0.04, *fix)
        if k % 2 == 1:
            e = estimator.estimate(t)
            true = truth.at(t)
            error = np.array([e.pose.x - true[0], e.pose.y - true[1],
                              math.remainder(e.pose.theta - true[2], math.tau), e.v_ox - vx, e.v_oy - vy,
                              e.omega - w])
            cycles.append(Cycle(t, error, e.covariance, e.status))
    return cycles


@pytest.mark.parametrize(("scale", "latency", "position_cm", "heading_mrad"),
                         [(1.0, 0.04, 0.5, 5.0), (2.0, 0.04, 0.6, 6.0), (4.0, 0.04, 1.0, 8.0),
                          (2.0, 0.0, 2.0, 25.0), (4.0, 0.0, 2.0, 25.0)])
def test_noise_up_to_4x_the_defaults_is_absorbed_not_a_divergence(
        truth: Truth, scale: float, latency: float, position_cm: float, heading_mrad: float) -> None:
    """The robust suite's noise levels (and its localiser 40 ms earlier than the service assumes) with the
    default configuration: never lost, the estimate's error a fraction of the fixes' own noise (20 mm at
    4x). Without the noise adaptation, 4x with 0 ms faulted at 9.6 s and 4x with 40 ms erred 1.26 cm
    (here 0.63); the latency mismatch costs the heading omega x 40 ms, up to 20 mrad, either way."""
    estimator = StateEstimator()
    cycles = drive_sim_sensors(estimator, truth, 20.0, suite_noise(scale, latency), seed=11)
    assert not any(c.status.diverged for c in cycles)
    errors = np.array([c.error for c in cycles[200:]])  # from 2 s on
    rms = np.sqrt(np.mean(errors**2, axis=0))
    assert math.hypot(rms[0], rms[1]) < position_cm / 100.0
    assert rms[2] < heading_mrad / 1000.0
    assert cycles[-1].status.converged
    noise_scale = cycles[-1].status.noise_scale
    if scale == 1.0:  # noise as configured: the configured figures stand
        assert noise_scale["pose"] < 1.5 and noise_scale["ground_velocity"] < 1.5
    else:  # the learnt factor follows the truth (configured 6 mm, 6 mm/s; true 5 mm x scale)
        assert noise_scale["ground_velocity"] == pytest.approx(scale * 5.0 / 6.0, rel=0.4)


def _jump(t: float, x: float, y: float, theta: float) -> tuple[float, float, float]:
    return (x + 1.0, y, theta) if t >= 5.0 else (x, y, theta)


def _garbage(t: float, x: float, y: float, theta: float) -> tuple[float, float, float]:
    if t < 5.0:
        return x, y, theta
    rng = np.random.default_rng(round(t * 1000))
    return tuple(rng.uniform(-5.0, 5.0, 3))  # type: ignore[return-value]


def _frozen(t: float, x: float, y: float, theta: float) -> tuple[float, float, float]:
    return (x, y, theta) if t < 5.0 else _FROZEN


_FROZEN = (0.0, 0.0, 0.0)  # the localiser sticks near the start while the vehicle drives on at 0.3 m/s


@pytest.mark.parametrize("scale", [1.0, 4.0])
@pytest.mark.parametrize(("fault", "sensor"), [(_jump, "pose"), (_garbage, "pose"), (_frozen, "pose"),
                                               (None, "ground_velocity")])
def test_a_genuine_sensor_fault_is_still_caught_at_any_noise_level(
        truth: Truth, scale: float, fault: PoseFault | None, sensor: str) -> None:
    """From t = 5 s: a pose fix 1 m off that stays there, garbage, a frozen fix, or (None) a ground-speed
    sensor mounted backwards. The learnt noise is bounded (10x its configured std), so each is inconsistent
    beyond the bound and the estimator declares itself lost, naming the sensor, within 25 samples + margin."""
    estimator = StateEstimator()
    cycles = drive_sim_sensors(estimator, truth, 9.0, suite_noise(scale), seed=12, pose_fault=fault,
                               velocity_sign=1.0 if fault is not None else -1.0)
    if fault is None:  # backwards from the start: wrong from the first sample; 25 at 50 Hz
        first = next(c.t for c in cycles if c.status.diverged)
        assert first < 1.5
    else:
        assert not any(c.status.diverged for c in cycles if c.t < 5.0)
        first = next(c.t for c in cycles if c.status.diverged)
        assert 5.0 < first < 5.0 + 25 * 0.05 + 1.5  # 25 fixes at 20 Hz, plus the frozen fix's drift
    reason = next(c.status.diverged_reason for c in cycles if c.status.diverged)
    assert sensor in reason and "10x" in reason


def test_one_outlier_moves_the_learnt_noise_by_a_bounded_step(truth: Truth) -> None:
    """Winsorised innovations: a single 1 m fix is rejected and barely inflates the pose noise."""
    estimator = StateEstimator()
    drive_sim_sensors(estimator, truth, 3.0, suite_noise(1.0), seed=13)
    before = estimator.estimate(3.0).status.noise_scale["pose"]
    p = truth.at(3.0 - 0.04)
    estimator.pose(3.0 - 0.04, p[0] + 1.0, p[1], p[2])
    status = estimator.estimate(3.0).status
    assert status.rejected["pose"] == 1 and not status.diverged
    assert status.noise_scale["pose"] < before * 1.5
