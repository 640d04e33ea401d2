"""The lateral-drift extension of paper Eq. 11: the altered heading, the drift filter, the strategies'
wiring, and a closed loop on a plant sliding sideways on a straight line (a lateral slope)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vtrack import paths
from vtrack.controllers import VirtualRobotController
from vtrack.errors import InfeasibleError, NonFiniteError, VtrackError
from vtrack.geometry import Pose2D, rotate
from vtrack.kinematics import Motion, VirtualRobot
from vtrack.strategies import (
    STRATEGY_NAMES,
    DriftFilter,
    FixedParameters,
    OracleParameters,
    make_strategy,
)
from vtrack.vehicle import DEFAULT_VEHICLE
from vtrack.virtual_trajectory import altered_heading, virtual_target

GAUGE_ROBOT = VirtualRobot(0.0, 0.0, DEFAULT_VEHICLE.gauge)


@given(x_o=st.floats(-0.15, 0.15), omega=st.floats(-2.0, 2.0), drift=st.floats(-0.1, 0.1),
       v=st.floats(0.45, 1.0))  # |x_o omega - drift| <= 0.4 m/s < V: feasible
def test_the_altered_heading_turns_the_centres_velocity_onto_the_path(x_o, omega, drift, v):
    alpha = altered_heading(x_o, omega, v, drift)
    # Body velocity of the centre: forward V cos(alpha), sideways -x_o' omega (rotation) + drift.
    along, across = rotate(alpha, v * math.cos(alpha), -x_o * omega + drift)
    assert across == pytest.approx(0.0, abs=1e-12)
    assert along == pytest.approx(v)


def test_zero_drift_is_the_papers_eq_11_and_infeasible_drift_is_refused():
    assert altered_heading(0.05, 1.0, 0.3) == altered_heading(0.05, 1.0, 0.3, 0.0) == math.asin(0.05 / 0.3)
    assert altered_heading(0.0, 0.0, 0.3, -0.015) == pytest.approx(math.asin(0.05))  # crab uphill
    with pytest.raises(InfeasibleError, match="v_drift"):
        altered_heading(0.0, 0.0, 0.3, 0.3)
    with pytest.raises(NonFiniteError):
        altered_heading(0.0, 0.0, 0.3, math.nan)
    line = paths.line(2.0, 0.3)
    target = virtual_target(line, 3.0, GAUGE_ROBOT, drift=-0.015)
    assert target.alpha == pytest.approx(math.asin(0.015 / line.sample(3.0).v))
    assert target.theta == pytest.approx(target.alpha)


def test_drift_filter_converges_with_its_time_constant_is_bounded_and_needs_motion():
    drift = DriftFilter(time_constant=0.5, bound=0.1, min_speed=0.05)
    # v_oy = -x_o' w + d: with the right x_o' only d is left.
    for i in range(301):
        value = drift.update(Motion(0.01 * i, 0.3, -0.04 * 0.5 - 0.02, 0.5, 0.2, 0.4), x_o=0.04)
        if i == 50:
            assert value == pytest.approx(-0.02 * (1.0 - math.exp(-1.0)), rel=1e-6)  # one time constant
    assert value == pytest.approx(-0.02, rel=0.01)
    for i in range(301, 1000):
        value = drift.update(Motion(0.01 * i, 0.3, 0.5, 0.0, 0.3, 0.3), x_o=0.0)
    assert value == 0.1  # bounded
    assert drift.update(Motion(10.0, 0.01, 0.5, 0.0, 0.0, 0.0), x_o=0.0) == 0.0  # crawling: not trusted
    assert drift.update(Motion(10.01, 0.3, 0.5, 0.0, 0.3, 0.3), x_o=0.0) == 0.0  # and forgotten
    with pytest.raises(VtrackError, match="time_constant"):
        DriftFilter(time_constant=0.0)


def test_naive_has_no_drift_term_and_the_virtual_robot_strategies_use_their_sources():
    sliding = [Motion(0.01 * i, 0.3, -0.015, 0.0, 0.3, 0.3) for i in range(300)]
    for name in STRATEGY_NAMES:
        strategy = make_strategy(name, DEFAULT_VEHICLE, fixed_robot=GAUGE_ROBOT)
        for motion in sliding:
            strategy.source.update(motion)
        if name in ("naive", "pure-pursuit"):
            assert strategy.source.drift() == 0.0
            assert getattr(strategy.controller, "drift", None) is None
        else:
            assert strategy.source.drift() == pytest.approx(-0.015, rel=0.01)
            assert isinstance(strategy.controller, VirtualRobotController)
            assert strategy.controller.drift() == strategy.source.drift()
        strategy.reset()
        assert strategy.source.drift() == 0.0
    off = make_strategy("predicted", DEFAULT_VEHICLE, drift=False)
    assert isinstance(off.controller, VirtualRobotController) and off.controller.drift is None
    assert FixedParameters(GAUGE_ROBOT).drift() == 0.0


def test_the_oracle_takes_the_true_drift_when_given_the_true_motion():
    oracle = OracleParameters(GAUGE_ROBOT, x_bound=0.15, y_bound=0.25, tread_bounds=(0.15, 1.5),
                              drift=DriftFilter())
    # Turning: Eq. 6 of the true motion is the true robot, and it explains all the lateral motion.
    oracle.set_true_motion(Motion(0.0, 0.3, -0.1 * 0.2, 0.2, 0.27, 0.33))
    assert oracle.truth.x == pytest.approx(0.1) and oracle.truth.tread == pytest.approx(0.3)
    assert oracle.drift() == pytest.approx(0.0)
    # Sliding sideways without turning (a slope): the robot is kept, the slide is the true drift.
    oracle.set_true_motion(Motion(0.01, 0.3, -0.01, 0.0, 0.3, 0.3))
    assert oracle.truth.x == pytest.approx(0.1) and oracle.drift() == pytest.approx(-0.01)
    oracle.set_true_motion(Motion(0.02, 0.3, 0.5, 0.0, 0.3, 0.3))
    assert oracle.drift() == 0.1  # bounded like the filter
    oracle.reset()
    assert oracle.drift() == 0.0


def test_a_nonfinite_drift_is_refused_before_it_reaches_the_belts():
    controller = VirtualRobotController(drift=lambda: math.inf)
    with pytest.raises(NonFiniteError, match="drift"):
        controller.command(paths.line(1.0, 0.3), 1.0, Pose2D(0.0, 0.0, 0.0), GAUGE_ROBOT)


def sliding_line_offset(name: str) -> float:
    """Mean lateral offset (m) over the last half of a 3 m line at 0.3 m/s on an ideal drive that slides
    to the right (world -y) at 1.5 cm/s, like the bench's slope; the strategy sees the exact motion."""
    trajectory = paths.line(3.0, 0.3)
    strategy = make_strategy(name, DEFAULT_VEHICLE, fixed_robot=GAUGE_ROBOT)
    x = y = th = 0.0
    v_l = v_r = 0.0
    offsets = []
    for i in range(int(trajectory.duration / 0.01)):
        t = 0.01 * i
        w = (v_r - v_l) / DEFAULT_VEHICLE.gauge
        slide_x, slide_y = rotate(-th, 0.0, -0.015)  # the world drift in the body frame
        robot = strategy.source.update(Motion(t, 0.5 * (v_r + v_l) + slide_x, slide_y, w, v_l, v_r))
        out = strategy.controller.command(trajectory, t, Pose2D(x, y, th), robot)
        v_l, v_r = out.command.left, out.command.right
        if t > 0.5 * trajectory.duration:
            offsets.append(y - trajectory.sample(t).y)
        v, w = 0.5 * (v_r + v_l), (v_r - v_l) / DEFAULT_VEHICLE.gauge
        for _ in range(10):
            x += 0.001 * v * math.cos(th)
            y += 0.001 * (v * math.sin(th) - 0.015)
            th += 0.001 * w
    return float(np.mean(offsets))


def test_crabbing_against_the_drift_removes_the_steady_offset_that_naive_keeps():
    naive, fixed = sliding_line_offset("naive"), sliding_line_offset("fixed")
    # Kanayama without integral action settles where K_theta sin(theta_e) balances the drift:
    # e_y ~ (K_theta / K_y) (v_drift / V) = (13.3 / 44.4) (0.015 / 0.3) m = 1.5 cm.
    assert naive == pytest.approx(-0.015, abs=0.003)
    assert abs(fixed) < 0.002
