"""SphereArPredictor (paper Section 4): continuity through turning switches, beats holding, hold, bounds.

These test the paper's structure, so they run without the plan model (PAPER: the default with the plan
model off); tests/test_vtrack_plan_model.py tests the predictor with it."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.kinematics import Motion, VirtualRobot
from vtrack.prediction import LevelFilter, PredictorConfig, SphereArPredictor, tread_angle, tread_from_angle

DT = 0.01
SPEED = 0.3
GAUGE_ROBOT = VirtualRobot(0.0, 0.0, 0.25)

PAPER = {"plan_model": False}
"""The predictor without the plan model (issue 22): the paper's structure alone."""


def true_robot(t: float) -> VirtualRobot:
    """A smoothly varying virtual robot (ground changing under the vehicle)."""
    return VirtualRobot(0.04 + 0.02 * math.sin(0.4 * t), 0.01 * math.cos(0.3 * t),
                        0.45 + 0.08 * math.sin(0.25 * t))


def yaw_rate(t: float) -> float:
    """Figure-eight-like turning: counter-clockwise, then clockwise, every 2 pi s."""
    return 0.6 * math.sin(0.5 * t)


def motion(t: float, rng: np.random.Generator | None = None) -> Motion:
    """Exact rigid-body motion realising true_robot(t) (inverse of paper Eq. 6), optionally noisy."""
    w, r = yaw_rate(t), true_robot(t)
    v_ox, v_oy = SPEED + w * r.y, -w * r.x
    if rng is not None:
        v_ox, v_oy, w = v_ox + rng.normal(0, 0.002), v_oy + rng.normal(0, 0.002), w + rng.normal(0, 0.003)
    return Motion(t, v_ox, v_oy, w, SPEED - yaw_rate(t) * r.tread / 2, SPEED + yaw_rate(t) * r.tread / 2)


def run(config: PredictorConfig, rng: np.random.Generator | None, seconds: float = 40.0):
    """Feed the motion; return per step (t, predicted robot, last measured robot, sphere)."""
    predictor = SphereArPredictor(config, GAUGE_ROBOT)
    out = []
    for i in range(int(seconds / DT)):
        t = i * DT
        predicted = predictor.update(motion(t, rng))
        out.append((t, predicted, predictor.measured, predictor.sphere))
    return out


def _rms_where_turning(results, k: int) -> tuple[np.ndarray, np.ndarray]:
    """RMS error (x, y, T') of the prediction and of holding the last measurement against the truth
    k steps ahead, over samples after 3 s where |w| > 0.1 rad/s (the parameters are observable)."""
    predicted, held = [], []
    for t, p, m, _ in results:
        future = t + k * DT
        if t > 3.0 and abs(yaw_rate(future)) > 0.1:
            r = true_robot(future)
            predicted.append((p.x - r.x, p.y - r.y, p.tread - r.tread))
            held.append((m.x - r.x, m.y - r.y, m.tread - r.tread))
    return np.sqrt(np.mean(np.square(predicted), axis=0)), np.sqrt(np.mean(np.square(held), axis=0))


RAW = {"level_noise": 0.0}
"""The AR prediction alone, on the raw samples (no level filter): its own properties."""


def test_prediction_is_continuous_through_ccw_to_cw_switches() -> None:
    config = PredictorConfig(**PAPER, horizon_steps=3, **RAW)
    results = run(config, None)
    after_start = [r for r in results if r[0] > 1.0]  # after the first informative samples
    sphere = np.array([s for *_, s in after_start])
    robots = np.array([(p.x, p.y, p.tread) for _, p, _, _ in after_start])
    switches = sum(1 for a, b in itertools.pairwise(results) if yaw_rate(a[0]) * yaw_rate(b[0]) < 0)
    assert switches >= 6
    # One step of the true robot moves < 0.3 mm. Around each switch the prediction holds while
    # |w| < 0.05 rad/s (0.33 s) and then catches up with what the truth did meanwhile (< 2.7 mm,
    # 1.0 mm, 6.7 mm): nothing larger may jump, in particular no flip to the other side.
    assert np.abs(np.diff(sphere, axis=0)).max() < 0.01
    assert np.all(np.abs(np.diff(robots, axis=0)).max(axis=0) < (3e-3, 2e-3, 8e-3))
    rms, _ = _rms_where_turning(results, 3)
    assert np.all(rms < 1e-4)  # noise-free: within 0.1 mm of the true robot 3 steps ahead


@pytest.mark.parametrize("k", [3, 5])
def test_prediction_beats_holding_the_last_measurement(k: int) -> None:
    clean, clean_held = _rms_where_turning(run(PredictorConfig(**PAPER, horizon_steps=k, **RAW), None), k)
    assert np.all(clean < 0.1 * clean_held)
    noisy_config = PredictorConfig(**PAPER, horizon_steps=k, **RAW)
    noisy, noisy_held = _rms_where_turning(run(noisy_config, np.random.default_rng(4)), k)
    assert np.all(noisy < 0.8 * noisy_held)


def test_level_filter_weighs_samples_by_information() -> None:
    """With noisy velocities, the information-weighted level filter brings every parameter's error well
    below raw Eq. 6's and below the raw AR prediction's. Keeping the level through the pauses at each
    reversal (the default's restart_std) costs T' here, 1.8 -> 2.6 mm, as much as the raw AR prediction's:
    this T' changes by up to 1.4 cm during a pause; in the robustness suite it pays (docs/benchmark.md)."""
    raw_ar, _ = _rms_where_turning(run(PredictorConfig(**PAPER, **RAW), np.random.default_rng(4)), 1)
    cases = ((PredictorConfig(**PAPER, restart_std=math.inf), (0.5, 0.8)),
             (PredictorConfig(**PAPER), (0.6, 1.1)))
    for config, share in cases:
        filtered, raw_eq6 = _rms_where_turning(run(config, np.random.default_rng(4)), 1)
        assert np.all(filtered < share[0] * raw_eq6)
        assert np.all(filtered < share[1] * raw_ar)


def test_hold_at_standstill_and_when_driving_straight_without_slip() -> None:
    predictor = SphereArPredictor(PredictorConfig(**PAPER), GAUGE_ROBOT)
    assert predictor.update(Motion(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) == GAUGE_ROBOT  # nothing seen yet
    for i in range(300):
        predictor.update(motion(i * DT))
    last, measured = predictor.predicted, predictor.measured
    for i in range(100):  # standstill, then straight driving with equal belts and no slip
        v = 0.0 if i < 50 else SPEED
        assert predictor.update(Motion(3.0 + i * DT, v, 0.0, 0.0, v, v)) == last
    assert predictor.measured == measured


@pytest.mark.parametrize("hold_while_straight", [True, False])
def test_nearly_straight_motion_holds_the_tread_and_by_default_the_centre(hold_while_straight: bool) -> None:
    config = PredictorConfig(**PAPER, omega_min=0.05, hold_while_straight=hold_while_straight)
    predictor = SphereArPredictor(config, GAUGE_ROBOT)
    for i in range(300):
        predictor.update(motion(i * DT))
    held = predictor.predicted
    # Sliding sideways at w = 0.02 rad/s: T' = (v_r - v_l)/w is not measurable; x_o' = -v_oy/w = 1 m
    # is, but it describes this nearly straight motion, not the next turn.
    for i in range(50):
        robot = predictor.update(Motion(3.0 + i * DT, SPEED, -0.02, 0.02, SPEED - 0.005, SPEED + 0.005))
    assert robot.tread == held.tread
    if hold_while_straight:
        assert robot == held
    else:
        assert robot.x == pytest.approx(predictor.config.x_bound)  # followed, clipped to the bound


def test_reset_returns_to_the_initial_robot() -> None:
    predictor = SphereArPredictor(PredictorConfig(**PAPER), GAUGE_ROBOT)
    for i in range(200):
        predictor.update(motion(i * DT))
    assert predictor.predicted != GAUGE_ROBOT
    predictor.reset()
    assert predictor.predicted == GAUGE_ROBOT and predictor.measured is None
    assert predictor.update(Motion(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) == GAUGE_ROBOT


finite = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite), min_size=1, max_size=60))
def test_outputs_are_finite_and_bounded_for_any_motion(samples: list[tuple[float, ...]]) -> None:
    config = PredictorConfig(**PAPER, x_bound=0.4, y_bound=0.3, tread_bounds=(0.2, 1.0))
    predictor = SphereArPredictor(config, GAUGE_ROBOT)
    for i, (v_ox, v_oy, w, v_l, v_r) in enumerate(samples):
        robot = predictor.update(Motion(i * DT, v_ox, v_oy, w, v_l, v_r))
        assert abs(robot.x) <= 0.4 and abs(robot.y) <= 0.3 and 0.2 <= robot.tread <= 1.0
        beta, gamma = predictor.sphere
        assert math.isfinite(beta) and abs(gamma) <= math.pi / 2


def test_tread_angle_round_trip_and_bounds() -> None:
    for tread, w in ((0.4, 0.3), (0.4, -0.3), (0.9, 1e-4)):
        assert tread_from_angle(tread_angle(0.3 + w * tread / 2, 0.3 - w * tread / 2, w), (0.1, 2.0)) == (
            pytest.approx(tread)
        )
    assert tread_from_angle(0.0, (0.1, 2.0)) == 2.0  # w = 0, belts differ: T' infinite
    assert tread_from_angle(math.pi / 2, (0.1, 2.0)) == 0.1  # belts equal while turning: T' = 0
    assert tread_from_angle(2.0, (0.1, 2.0)) == 0.1  # T' < 0
    assert tread_from_angle(math.pi + 0.5, (0.1, 2.0)) == pytest.approx(1.0 / math.tan(0.5))


def test_bad_configuration_and_input_are_refused() -> None:
    with pytest.raises(VtrackError, match="order"):
        PredictorConfig(**PAPER, order=0)
    with pytest.raises(VtrackError, match="tread_bounds"):
        PredictorConfig(**PAPER, tread_bounds=(0.5, 0.2))
    with pytest.raises(VtrackError, match="x_bound"):
        PredictorConfig(**PAPER, x_bound=-1.0)
    with pytest.raises(NonFiniteError):
        Motion(0.0, math.nan, 0.0, 0.0, 0.0, 0.0)  # a Motion cannot even carry NaN to the predictor
    for field in ("noise_scale_max", "noise_window"):
        with pytest.raises(VtrackError, match=field):
            PredictorConfig(**PAPER, **{field: 0.5})
    with pytest.raises(VtrackError, match="restart_std"):
        PredictorConfig(**PAPER, restart_std=0.0)
    with pytest.raises(VtrackError, match="fade_window"):
        PredictorConfig(**PAPER, fade_window=0.5)


def _noisy_level(filt: LevelFilter, sigma: float, n: int, rng: np.random.Generator, level: float = 0.0,
                 information: float = 1.0) -> list[float]:
    return [filt.update(level + rng.normal(0.0, sigma), information) for _ in range(n)]


def test_level_filter_learns_noise_larger_than_configured() -> None:
    """Told 5 mm/s, fed 60 (the estimator's v_oy at 4x the sensor noise): the learnt filter's level
    error is under a third of the fixed one's, and its noise scale is near the truth (12)."""
    errors = {}
    for scale_max in (1.0, 20.0):
        filt = LevelFilter(0.005, 0.001, 4.0, 10, scale_max=scale_max)
        levels = np.array(_noisy_level(filt, 0.06, 2000, np.random.default_rng(1)))
        errors[scale_max] = float(np.sqrt(np.mean(levels[500:] ** 2)))
        if scale_max > 1.0:
            assert 8.0 < filt.noise_scale <= 20.0
    assert errors[20.0] < errors[1.0] / 3.0


def test_level_filter_noise_scale_stays_one_at_the_configured_noise() -> None:
    filt = LevelFilter(0.005, 0.001, 4.0, 10, scale_max=20.0)
    _noisy_level(filt, 0.004, 2000, np.random.default_rng(2))
    assert filt.noise_scale < 1.3


def test_level_filter_follows_a_step_instead_of_learning_it_as_noise() -> None:
    filt = LevelFilter(0.005, 0.001, 4.0, 10, scale_max=20.0)
    _noisy_level(filt, 0.005, 500, np.random.default_rng(5))
    after = _noisy_level(filt, 0.005, 30, np.random.default_rng(6), level=0.5)  # a new ground
    assert after[-1] == pytest.approx(0.5, abs=0.02)
    assert filt.noise_scale < 8.0  # the first samples of the step leak into it (5.6 here), bounded


def test_level_filter_restart_keeps_the_level_unless_restart_std_is_inf() -> None:
    for restart_std, expected in ((0.03, 0.05), (math.inf, 0.5)):
        filt = LevelFilter(0.005, 0.001, 4.0, 10, restart_std=restart_std)
        _noisy_level(filt, 0.001, 200, np.random.default_rng(3), level=0.05)
        filt.restart()
        if math.isfinite(restart_std):
            assert filt.std == pytest.approx(restart_std)
        # the first sample after the pause, a poor one: 0.45 off at information 0.05 (sigma 0.1)
        assert filt.update(0.5, 0.05) == pytest.approx(expected, abs=0.01)


def test_one_level_per_turning_direction() -> None:
    """y_o' = +3 cm turning left, -3 cm turning right (longitudinal slip): with a level per direction
    each turn starts at its own direction's level; with one level it starts at the other turn's."""
    def turn(predictor: SphereArPredictor, w: float, y: float, t0: float, n: int) -> VirtualRobot:
        for i in range(n):
            robot = predictor.update(Motion(t0 + i * DT, SPEED + w * y, -w * 0.05, w, SPEED - w * 0.2,
                                            SPEED + w * 0.2))
        return robot

    first = {}
    for per_direction in (True, False):
        config = PredictorConfig(**PAPER, level_per_direction=per_direction)
        predictor = SphereArPredictor(config, GAUGE_ROBOT)
        turn(predictor, 0.8, 0.03, 0.0, 300)
        turn(predictor, -0.8, -0.03, 3.0, 300)
        first[per_direction] = turn(predictor, 0.8, 0.03, 6.0, 2)
    assert first[True].y == pytest.approx(0.03, abs=1e-3)
    assert first[False].y < 0.0


def test_level_filter_options_follow_what_a_constant_level_lags() -> None:
    """The ablation's options (off by default): a level linear in |w| follows a parameter that changes
    with the turning rate through a corner; fading follows a ramp."""
    rng = np.random.default_rng(7)
    corner = [abs(2.0 * math.sin(math.pi * (i % 60) / 60)) for i in range(3000)]  # |w| 0 -> 2 -> 0
    errors = {}
    for slope_std in (0.0, 0.05):
        filt = LevelFilter(0.005, 0.001, 4.0, 10, slope_std=slope_std)
        out = [filt.update(0.1 - 0.02 * u + rng.normal(0, 0.002), 1.0, u) for u in corner]
        truth = 0.1 - 0.02 * np.array(corner)
        errors[slope_std] = np.sqrt(np.mean((np.array(out) - truth)[500:] ** 2))
    assert errors[0.05] < 0.5 * errors[0.0]
    lag = {}
    for fade_window in (0.0, 30.0):  # a ramp of 1 mrad per step, as fast as the random walk's sigma
        filt = LevelFilter(0.005, 0.001, 4.0, 1000, fade_window=fade_window)
        out = [filt.update(1e-3 * i + rng.normal(0, 0.002), 1.0) for i in range(2000)]
        lag[fade_window] = np.mean([1e-3 * i - o for i, o in enumerate(out)][500:])
    assert 0.0 < lag[30.0] < 0.5 * lag[0.0]
