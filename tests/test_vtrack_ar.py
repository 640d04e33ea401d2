"""Online AR models: coefficient recovery, prediction better than holding, guards."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vtrack.ar import IntegratedAR, RecursiveAR
from vtrack.errors import NonFiniteError, VtrackError


def _ar2_series(n: int, a1: float, a2: float, c: float = 0.0, sigma: float = 0.1, seed: int = 3
                ) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = c + a1 * y[k - 1] + a2 * y[k - 2] + rng.normal(0.0, sigma)
    return y


def test_recovers_the_coefficients_of_an_ar2_series() -> None:
    y = _ar2_series(6000, 1.2, -0.5)
    model = RecursiveAR(2, 0.999)
    for value in y:
        model.update(float(value))
    a1, a2 = model.coefficients
    assert a1 == pytest.approx(1.2, abs=0.03)
    assert a2 == pytest.approx(-0.5, abs=0.03)


def test_recovers_an_intercept() -> None:
    y = _ar2_series(6000, 0.6, -0.2, c=0.5)
    model = RecursiveAR(2, 1.0, intercept=True)
    for value in y:
        model.update(float(value))
    a1, a2, c = model.coefficients
    assert (a1, a2, c) == pytest.approx((0.6, -0.2, 0.5), abs=0.04)


@pytest.mark.parametrize(("k", "optimal", "held"), [(1, 0.100, 0.122), (3, 0.182, 0.251)])
def test_beats_hold_last_value_on_an_ar2_series(k: int, optimal: float, held: float) -> None:
    """RMS errors against the theory for this process (sigma 0.1; psi weights 1, 1.2, 0.94; rho 0.8,
    0.46, 0.152): the k-step optimum sigma sqrt(sum psi^2) and holding sqrt(2 gamma_0 (1 - rho_k))."""
    y = _ar2_series(4000, 1.2, -0.5)
    model = RecursiveAR(2, 0.995)
    model_errors, hold_errors = [], []
    for i in range(len(y) - k):
        model.update(float(y[i]))
        if i > 200:
            model_errors.append(model.predict(k) - y[i + k])
            hold_errors.append(y[i] - y[i + k])
    rms_model = math.sqrt(np.mean(np.square(model_errors)))
    rms_hold = math.sqrt(np.mean(np.square(hold_errors)))
    assert rms_hold == pytest.approx(held, rel=0.1)
    assert rms_model == pytest.approx(optimal, rel=0.1)
    assert rms_model < 0.85 * rms_hold


def test_untrained_model_holds_the_last_value() -> None:
    model = RecursiveAR(3, 0.99)
    with pytest.raises(VtrackError, match="no samples"):
        model.predict(1)
    model.update(2.5)
    assert model.predict(4) == 2.5
    integrated = IntegratedAR(3, 0.99)
    integrated.update(-1.0)
    assert integrated.predict(3) == -1.0


def test_integrated_model_extrapolates_a_ramp_and_ignores_offsets() -> None:
    a, b = IntegratedAR(3, 0.99), IntegratedAR(3, 0.99)
    for i in range(200):
        value = 0.01 * i + 0.002 * math.sin(0.1 * i)
        a.update(value)
        b.update(value + 4 * math.pi)  # an unwrapped angle two turns further
    assert b.predict(5) - 4 * math.pi == pytest.approx(a.predict(5), abs=1e-9)
    expected = 0.01 * 204 + 0.002 * math.sin(20.4)
    assert a.predict(5) == pytest.approx(expected, abs=1e-3)
    assert abs((199 * 0.01 + 0.002 * math.sin(19.9)) - expected) > 0.04  # holding would miss by 4 cm


def test_restart_keeps_the_fit_and_drops_the_samples() -> None:
    model = IntegratedAR(2, 0.99)
    for i in range(100):
        model.update(0.01 * i)
    fitted = model.increments.coefficients
    model.restart()
    assert model.last is None and model.increments.coefficients == fitted
    model.update(5.0)
    assert model.predict(2) == 5.0  # no increment yet after the gap: hold, not a jump from 0.99 to 5


def test_predictions_stay_inside_the_recent_envelope_after_a_spike() -> None:
    model = RecursiveAR(3, 0.95)
    for i in range(300):
        model.update(math.sin(0.05 * i))
    model.update(1e6)  # a wild sample: an explosive fit must not leak out unbounded
    for k in (1, 10, 100):
        prediction = model.predict(k)
        assert math.isfinite(prediction)
        history_low, history_high = -1.0, 1e6
        spread = history_high - history_low
        assert history_low - spread <= prediction <= history_high + spread


@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=80), st.integers(1, 20))
def test_predictions_are_finite_and_bounded_for_any_series(values: list[float], k: int) -> None:
    model = RecursiveAR(2, 0.9, intercept=True)
    for v in values:
        model.update(v)
    recent = values[-20:]
    spread = max(recent) - min(recent)
    prediction = model.predict(k)
    assert math.isfinite(prediction)
    assert min(recent) - spread - 1e-9 <= prediction <= max(recent) + spread + 1e-9
    assert all(math.isfinite(c) for c in model.coefficients)


def test_bad_input_is_refused() -> None:
    model = RecursiveAR(2, 0.99)
    with pytest.raises(NonFiniteError):
        model.update(math.nan)
    with pytest.raises(NonFiniteError):
        IntegratedAR(2, 0.99).update(math.inf)
    model.update(1.0)
    with pytest.raises(VtrackError, match="horizon"):
        model.predict(0)
    with pytest.raises(VtrackError, match="order"):
        RecursiveAR(0, 0.99)
    with pytest.raises(VtrackError, match="forgetting"):
        RecursiveAR(2, 1.5)
    with pytest.raises(VtrackError, match="initial coefficients"):
        RecursiveAR(2, 0.99, initial=[1.0])
