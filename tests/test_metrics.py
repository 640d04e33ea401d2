"""vtrack.metrics on synthetic paths whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.metrics import desired_at, path_errors, position_errors, run_metrics, summarise

DT = 0.01


def _circle(n: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) * DT
    phase = 0.3 * t / radius
    return t, radius * np.sin(phase), radius * (1.0 - np.cos(phase)), phase


def _metrics(t, x, y, theta, dx, dy, dtheta, left=None, right=None, saturated=None):
    n = len(t)
    return run_metrics(
        t, x, y, theta, {"x": dx, "y": dy, "theta": dtheta},
        cmd_left=np.full(n, 0.3) if left is None else left,
        cmd_right=np.full(n, 0.3) if right is None else right,
        saturated=np.zeros(n, bool) if saturated is None else saturated,
    )


def test_constant_radial_offset_on_a_circle_gives_that_offset_as_rms_and_max() -> None:
    t, x, y, theta = _circle(2000)
    # actual path on a circle of radius 1.03 about the same centre (0, 1), at the same phase
    ax, ay = 1.03 * np.sin(theta), 1.0 - 1.03 * np.cos(theta)
    m = _metrics(t, ax, ay, theta, x, y, theta)
    assert m.rms_m == pytest.approx(0.03, abs=1e-12)
    assert m.max_m == pytest.approx(0.03, abs=1e-12)
    assert m.final_m == pytest.approx(0.03, abs=1e-12)
    assert m.heading_rms_rad == 0.0


def test_linearly_growing_error_has_the_discrete_rms_of_a_ramp() -> None:
    n, final = 1001, 0.1
    t = np.arange(n) * DT
    dx = 0.3 * t
    lag = final * np.arange(n) / (n - 1)  # falling behind along the path
    m = _metrics(t, dx - lag, np.zeros(n), np.zeros(n), dx, np.zeros(n), np.zeros(n))
    expected = final * math.sqrt((2 * n - 1) / (6 * (n - 1)))
    assert m.rms_m == pytest.approx(expected, rel=1e-12)
    assert m.max_m == pytest.approx(final)
    assert m.duration_s == pytest.approx(n * DT)


def test_heading_error_is_wrapped_across_pi() -> None:
    n = 10
    t = np.arange(n) * DT
    zeros = np.zeros(n)
    m = _metrics(t, zeros, zeros, np.full(n, math.pi - 0.01), zeros, zeros, np.full(n, -math.pi + 0.01))
    assert m.heading_rms_rad == pytest.approx(0.02, abs=1e-9)


def test_effort_saturation_and_command_rate() -> None:
    n = 200
    t = np.arange(n) * DT
    zeros = np.zeros(n)
    left = np.full(n, 0.3)
    right = np.where(np.arange(n) < 100, 0.4, 0.2)  # one step of -0.2 m/s between two samples
    saturated = np.arange(n) >= 150
    m = _metrics(t, zeros, zeros, zeros, zeros, zeros, zeros, left, right, saturated)
    assert m.effort_mps == pytest.approx(math.sqrt((0.09 + (0.16 + 0.04) / 2) / 2))
    assert m.saturation_s == pytest.approx(50 * DT)
    # one rate sample of 20 m/s^2 among 2 * 199
    assert m.effort_rate_mps2 == pytest.approx(math.sqrt(20.0**2 / 398))


def test_desired_at_interpolates_heading_on_the_circle_and_clamps_the_ends() -> None:
    arrays = {"t": np.array([0.0, 1.0]), "x": np.array([0.0, 1.0]), "y": np.array([0.0, 2.0]),
              "theta": np.array([math.pi - 0.1, -math.pi + 0.1])}
    d = desired_at(arrays, [-1.0, 0.5, 2.0])
    assert d["x"].tolist() == [0.0, 0.5, 1.0]
    assert d["y"].tolist() == [0.0, 1.0, 2.0]
    assert abs(abs(d["theta"][1]) - math.pi) < 1e-9  # through pi, not through 0
    assert d["theta"][2] == pytest.approx(-math.pi + 0.1)


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-5, 5), st.floats(-5, 5), st.floats(0.0, 0.2))
def test_errors_do_not_depend_on_the_world_frame(angle: float, sx: float, sy: float, offset: float) -> None:
    t, x, y, theta = _circle(300)
    ax, ay = x + offset * np.cos(3 * t), y + offset * np.sin(5 * t)
    c, s = math.cos(angle), math.sin(angle)

    def moved(px, py):
        return c * px - s * py + sx, s * px + c * py + sy

    base = position_errors(ax, ay, x, y)
    rx, ry = moved(ax, ay)
    dx, dy = moved(x, y)
    np.testing.assert_allclose(position_errors(rx, ry, dx, dy), base, atol=1e-9)
    m = _metrics(t, ax, ay, theta, x, y, theta)
    assert m.rms_m <= m.max_m + 1e-15


def test_summary_over_seeds() -> None:
    s = summarise([0.01, 0.02, 0.03])
    assert (s.mean, s.n) == (pytest.approx(0.02), 3)
    assert s.spread == pytest.approx(0.01)
    assert summarise([0.5]).spread == 0.0


@pytest.mark.parametrize(
    ("values", "error", "words"),
    [([], VtrackError, "empty"), ([1.0, float("nan")], NonFiniteError, "sample 1")],
)
def test_summary_refuses_bad_input(values, error, words) -> None:
    with pytest.raises(error, match=words):
        summarise(values)


def test_bad_run_input_is_named() -> None:
    t = np.arange(5) * DT
    zeros = np.zeros(5)
    with pytest.raises(VtrackError, match="desired_x has 4 samples"):
        position_errors(zeros, zeros, zeros[:4], zeros[:4])
    with pytest.raises(NonFiniteError, match="theta is not finite at sample 2"):
        _metrics(t, zeros, zeros, np.array([0, 0, np.inf, 0, 0.0]), zeros, zeros, zeros)
    with pytest.raises(VtrackError, match="strictly increasing, not at sample 3"):
        _metrics(np.array([0, 0.01, 0.02, 0.02, 0.03]), zeros, zeros, zeros, zeros, zeros, zeros)
    with pytest.raises(VtrackError, match="at least one sample"):
        _metrics(np.array([]), [], [], [], [], [], [], [], [], [])


def test_path_error_is_the_distance_to_the_polyline_whatever_the_timing() -> None:
    path_x, path_y = np.array([0.0, 1.0, 1.0]), np.array([0.0, 0.0, 1.0])  # an L: east, then north
    points_x = np.array([0.5, 1.2, 1.03, 2.0, -0.3])
    points_y = np.array([0.03, 0.5, 0.9, 2.0, -0.4])
    expected = [0.03, 0.2, 0.03, math.hypot(1.0, 1.0), 0.5]
    np.testing.assert_allclose(path_errors(points_x, points_y, path_x, path_y, chunk=2), expected, atol=1e-12)
    _, x, y, _ = _circle(500)
    lagging = path_errors(x[:-100], y[:-100], x, y)  # on the path, 1 s behind the clock
    np.testing.assert_allclose(lagging, 0.0, atol=1e-5)
    assert position_errors(x[:-100], y[:-100], x[100:], y[100:]).min() > 0.29
    assert path_errors([3.0], [4.0], [0.0], [0.0]).tolist() == [5.0]
