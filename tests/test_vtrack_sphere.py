"""The virtual centre on the unit sphere (paper Eqs. 19-21): consistency with Eq. 6, continuity, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vtrack.errors import NonFiniteError
from vtrack.kinematics import UnobservableError, virtual_robot
from vtrack.sphere import SphereTrack, from_lonlat, homogeneous, project, reconstruct, to_lonlat

speeds = st.floats(-1.0, 1.0, allow_nan=False)
rates = st.floats(0.01, 2.0).flatmap(lambda w: st.sampled_from((w, -w)))


@given(v_ox=speeds, v_oy=speeds, omega=rates, v_r=speeds, v_l=speeds)
def test_sphere_round_trip_reproduces_eq6(v_ox: float, v_oy: float, omega: float, v_r: float, v_l: float
                                          ) -> None:
    robot = virtual_robot(v_ox, v_oy, omega, v_r, v_l)
    beta, gamma = to_lonlat(project(homogeneous(v_ox, v_oy, omega, v_r, v_l)))
    x, y = reconstruct(beta, gamma, x_bound=1e6, y_bound=1e6)
    assert x == pytest.approx(robot.x, rel=1e-9, abs=1e-9)
    assert y == pytest.approx(robot.y, rel=1e-9, abs=1e-9)


def test_antipodes_are_the_same_virtual_centre() -> None:
    h = homogeneous(0.31, -0.012, 0.4, 0.4, 0.2)
    p = project(h)
    q = project((-h[0], -h[1], -h[2]))
    assert reconstruct(*to_lonlat(p)) == pytest.approx(reconstruct(*to_lonlat(q)))
    assert sum(a * a for a in p) == pytest.approx(1.0)


def test_zero_and_non_finite_vectors_are_refused() -> None:
    with pytest.raises(UnobservableError):
        project((0.0, 0.0, 0.0))
    with pytest.raises(NonFiniteError):
        project((math.nan, 0.0, 1.0))
    with pytest.raises(NonFiniteError):
        homogeneous(0.3, math.inf, 0.1, 0.3, 0.3)
    with pytest.raises(NonFiniteError):
        reconstruct(math.nan, 0.0)


@given(beta=st.floats(-20.0, 20.0), gamma=st.floats(-math.pi / 2, math.pi / 2))
def test_reconstruction_is_bounded_and_finite_everywhere(beta: float, gamma: float) -> None:
    x, y = reconstruct(beta, gamma, x_bound=0.4, y_bound=0.3)
    assert math.isfinite(x) and math.isfinite(y)
    assert abs(x) <= 0.4 and abs(y) <= 0.3


def test_reconstruction_on_the_equator_saturates_with_the_right_sign() -> None:
    # z_s = 0: the virtual centre is at infinity in the direction (x_s, y_s).
    x, y = reconstruct(0.0, math.pi / 2 - 1e-12, x_bound=0.5, y_bound=0.5)
    assert x == 0.5 and abs(y) < 1e-9
    assert reconstruct(math.pi / 2, 0.0, x_bound=0.5, y_bound=0.5) == (0.0, 0.5)


def test_chart_round_trip() -> None:
    for p in (project((0.1, -0.2, 0.9)), project((-0.7, 0.1, -0.2)), project((0.0, 1.0, 0.0))):
        assert from_lonlat(*to_lonlat(p)) == pytest.approx(p, abs=1e-12)


def _switching_motion(w: float, slip: float) -> tuple[float, float, float]:
    """h for a fixed virtual robot (x_o' 0.05, y_o' 0.02, T' 0.4) at yaw rate w plus a longitudinal slip."""
    x_o, y_o = 0.05, 0.02
    return homogeneous(v_ox=0.3 + w * y_o - slip, v_oy=-w * x_o, omega=w,
                       v_r=0.3 + w * 0.2, v_l=0.3 - w * 0.2)


def test_track_keeps_the_representative_through_a_ccw_to_cw_switch() -> None:
    """No slip: h = w (x_o', y_o', 1) passes through zero and P_s = h/|h| jumps to the antipode when
    w changes sign; the tracked representative stays put and so does (beta, gamma)."""
    track = SphereTrack()
    rates = [w for w in np.linspace(0.5, -0.5, 1000)]  # even count: w = 0 itself is not sampled
    raw = np.array([project(_switching_motion(w, 0.0)) for w in rates])
    lonlat = np.array([track.update(_switching_motion(w, 0.0)) for w in rates])
    assert np.linalg.norm(np.diff(raw, axis=0), axis=1).max() == pytest.approx(2.0)
    assert np.ptp(lonlat, axis=0).max() < 1e-12
    assert reconstruct(*lonlat[-1]) == pytest.approx((0.05, 0.02))


def test_track_is_continuous_through_the_equator() -> None:
    """With a constant slip h never vanishes: P_s crosses the equator (the centre passes through
    infinity) in small steps, and the centre is recovered on both sides of the switch."""
    track = SphereTrack()
    n, slip = 20001, 0.003
    lonlat = np.array([track.update(_switching_motion(w, slip)) for w in np.linspace(0.5, -0.5, n)])
    assert np.abs(np.diff(lonlat, axis=0)).max() < 0.02
    assert np.ptp(lonlat[:, 0]) > 2.0  # the longitude really swept round
    for i, w in ((0, 0.5), (n - 1, -0.5)):
        x, y = reconstruct(*lonlat[i])
        assert x == pytest.approx(0.05, abs=1e-9)
        assert y == pytest.approx(0.02 - slip / w, abs=1e-9)


def test_longitude_is_unwrapped_over_whole_turns() -> None:
    # h turning about the chart's polar (body x) axis: beta must grow past 2 pi without jumps.
    track = SphereTrack()
    betas = [track.update((0.1, math.sin(a), math.cos(a)))[0] for a in np.linspace(0.0, 5 * math.pi, 500)]
    assert np.all(np.diff(betas) > 0.0)
    assert betas[-1] == pytest.approx(5 * math.pi, abs=1e-9)


def _pole_distance_deg(h: np.ndarray, pole: np.ndarray) -> np.ndarray:
    u = h / np.linalg.norm(h, axis=1)[:, None]
    return np.degrees(np.arccos(np.clip(np.abs(u @ pole), 0.0, 1.0)))


def test_chart_pole_is_away_from_turning_and_straight_slipping_motion() -> None:
    """The documented choice (pole on body x): turning and straight driving with slip keep clear of it,
    where the paper's vertical pole (z) would be singular exactly while turning."""
    rng = np.random.default_rng(7)
    n = 5000
    w = rng.choice([-1.0, 1.0], n) * rng.uniform(0.05, 1.5, n)
    turning = np.c_[rng.uniform(-0.1, 0.1, n) * w, rng.uniform(-0.1, 0.1, n) * w, w]
    slip = rng.choice([-1.0, 1.0], n) * rng.uniform(0.005, 0.05, n)
    straight = np.c_[rng.uniform(-0.005, 0.005, n), slip, rng.uniform(-0.02, 0.02, n)]
    # In the chart gamma = asin(x_s): the pole is where |x_s| = 1.
    for h in (turning, straight):
        gammas = np.array([to_lonlat(project(tuple(row)))[1] for row in h])
        assert np.degrees(np.pi / 2 - np.abs(gammas)).min() > 45.0
    assert _pole_distance_deg(turning, np.array([0.0, 0.0, 1.0])).min() < 1.0
