"""The plan model (vtrack.plan_model) against known ground truth, Eq. 6's covariance against Monte Carlo,
and the predictor using the plan: the parameters of the coming turn before the turn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vtrack import paths
from vtrack.controllers import VirtualRobotController
from vtrack.errors import VtrackError
from vtrack.geometry import Pose2D, rotate
from vtrack.kinematics import Motion, UnobservableError, VirtualRobot, eq6_covariance, virtual_robot
from vtrack.plan_model import (
    BELT_KNOTS,
    KNOTS,
    PlanModel,
    PlanPoint,
    belt_curvature,
    commanded_belt_curvature,
    curvature_of,
    plan_point,
)
from vtrack.prediction import PredictorConfig, SphereArPredictor
from vtrack.strategies import RadiusTable
from vtrack.virtual_trajectory import DEFAULT_DT_ALPHA, target_values, virtual_target

GAUGE = 0.25


def true_robot(kappa: float) -> VirtualRobot:
    """A crawler whose parameters grow steeply with |kappa|, mirrored for right turns (y_o' changes sign)."""
    k = min(abs(kappa), KNOTS[-1])
    return VirtualRobot(0.01 + 0.01 * k, math.copysign(0.004 * k * k, -kappa), GAUGE * (1.1 + 0.1 * k))


def turning_sample(robot: VirtualRobot, v: float, omega: float, rng: np.random.Generator,
                   sigma: float) -> tuple[float, float, float, float, float]:
    """(v_ox, v_oy, omega, v_r, v_l) of a body moving as `robot` (paper Eq. 5), with noise on v_ox, v_oy."""
    v_r, v_l = v + 0.5 * omega * robot.tread, v - 0.5 * omega * robot.tread
    v_ox = 0.5 * (v_r + v_l) + robot.y * omega
    v_oy = -robot.x * omega
    return v_ox + sigma * rng.standard_normal(), v_oy + sigma * rng.standard_normal(), omega, v_r, v_l


def feed(model: PlanModel, kappas: np.ndarray, rng: np.random.Generator, sigma: float) -> None:
    for kappa in kappas:
        omega = 0.3 * kappa
        if abs(omega) < 0.05:
            continue
        v_ox, v_oy, _, v_r, v_l = turning_sample(true_robot(kappa), 0.3, omega, rng, sigma)
        var = sigma * sigma / (omega * omega)
        model.update(kappa, omega, -v_oy, v_ox - 0.5 * (v_r + v_l), v_r - v_l, (var, var, var))


def test_the_plan_model_learns_a_known_curvature_dependence_without_bias() -> None:
    rng = np.random.default_rng(1)
    model = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=1.0, prior_std=0.1)
    feed(model, rng.uniform(-5.0, 5.0, 20_000), rng, sigma=0.002)
    for kappa in (-4.0, -2.0, -1.0, 1.0, 2.0, 3.0, 4.0):
        truth, got = true_robot(kappa), VirtualRobot(*model.at(kappa))
        # piecewise linear between knots: exact at knots, within the curvature's interpolation error between
        assert got.x == pytest.approx(truth.x, abs=5e-4) and got.tread == pytest.approx(truth.tread, abs=5e-4)
        assert got.y == pytest.approx(truth.y, abs=2e-3)
    # unbiased: the mean error at a knot over independent runs is far below its spread
    errors = []
    for seed in range(8):
        r = np.random.default_rng(100 + seed)
        m = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=1.0, prior_std=0.1)
        feed(m, np.full(300, 2.0), r, sigma=0.02)
        errors.append(m.at(2.0)[0] - true_robot(2.0).x)
    assert abs(np.mean(errors)) < 3.0 * np.std(errors) / math.sqrt(len(errors)) + 1e-4


def test_the_plan_models_std_shrinks_where_it_has_data_and_stays_at_the_prior_elsewhere() -> None:
    rng = np.random.default_rng(2)
    model = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.99, prior_std=0.05)
    assert model.std(2.0)[0] == pytest.approx(0.05)
    feed(model, np.full(2000, 2.0), rng, sigma=0.005)  # forgetting 0.99 with only one curvature excited
    assert model.std(2.0)[0] < 0.005
    # the other direction never seen, and no wind-up where nothing excites it (bounded forgetting): both at
    # the prior, scaled by the innovations' mean normalised square (~1)
    assert model.std(-2.0)[0] == pytest.approx(0.05, rel=0.1)
    assert model.std(5.0)[0] <= model.std(-2.0)[0] + 1e-12


def test_a_direction_not_fed_yet_reads_the_other_mirrored_until_its_first_sample() -> None:
    """Only left turns so far: the first right turn reads the left's knots, y_o' mirrored (a symmetric
    crawler), at the prior's std; from its first sample on it is a fit of its own. Without `mirror`, or
    with a radius table's values for that direction, the seed stays."""
    rng = np.random.default_rng(6)
    mirrored = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.998, prior_std=0.05, mirror=True)
    plain = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.998, prior_std=0.05)
    for model in (mirrored, plain):
        feed(model, np.linspace(0.5, 4.0, 2000), rng, sigma=0.002)
    x, y, tread = mirrored.at(2.0)
    assert mirrored.at(-2.0) == pytest.approx((x, -y, tread))
    assert x == pytest.approx(true_robot(2.0).x, abs=2e-3)
    assert mirrored.std(-2.0)[0] == pytest.approx(0.05, rel=0.1)  # as uncertain as the seed: not driven yet
    assert plain.at(-2.0) == pytest.approx((0.0, 0.0, GAUGE))
    feed(mirrored, np.full(1, -2.0), rng, sigma=0.002)  # its first sample: its own fit from now on
    right = mirrored.at(-2.0)
    shifted = VirtualRobot(0.08, 0.0, 0.5)
    for _ in range(300):
        v_ox, v_oy, omega, v_r, v_l = turning_sample(shifted, 0.3, 0.6, rng, 0.002)
        var = 0.002**2 / omega**2
        mirrored.update(2.0, omega, -v_oy, v_ox - 0.5 * (v_r + v_l), v_r - v_l, (var, var, var))
    assert mirrored.at(2.0)[0] > x + 0.01 and mirrored.at(-2.0) == pytest.approx(right)
    table = RadiusTable.from_rows([(0.5, "ccw", VirtualRobot(0.02, -0.01, 0.4)),
                                   (0.5, "cw", VirtualRobot(0.03, 0.01, 0.5))])
    seeded = PlanModel(table.by_path_curvature(GAUGE), forgetting=0.998, prior_std=0.05, mirror=True)
    feed(seeded, np.linspace(0.5, 4.0, 500), rng, sigma=0.002)
    assert seeded.at(-2.0) == pytest.approx((0.03, 0.01, 0.5))


def test_the_first_reversal_reads_the_other_directions_model_not_the_seed() -> None:
    """Fused with the plan model, a first right turn that starts slowly (0.06 rad/s: 3 cm of x_o' noise in
    each sample) while the plan asks for the left turns' curvature mirrored leans on the plan model: with
    the mirror, the left turns' x_o' and T'; without it, the seed's (the gauge robot: x_o' 0, the dive
    the demo showed at its reversal)."""
    robot = VirtualRobot(0.05, 0.02, 0.4)
    first = {}
    for mirror in (True, False):
        config = PredictorConfig(mirror_unseen_direction=mirror)
        predictor = SphereArPredictor(config, VirtualRobot(0.0, 0.0, GAUGE))
        rng = np.random.default_rng(7)
        for k in range(303):
            omega, now = (0.6, robot) if k < 300 else (-0.06, VirtualRobot(robot.x, -robot.y, robot.tread))
            if k >= 300:  # the plan asks for a right turn as tight as the left ones
                predictor.set_plan(PlanPoint(-2.0, -2.0, 0.3))
            v_ox, v_oy, _, v_r, v_l = turning_sample(now, 0.3, omega, rng, 0.002)
            first[mirror] = predictor.update(Motion(0.01 * k, v_ox, v_oy, omega, v_l, v_r,
                                                    (4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-6)))
    assert first[True].tread == pytest.approx(robot.tread, abs=0.01) and first[False].tread < 0.35
    assert first[True].x == pytest.approx(robot.x, abs=0.015) and first[False].x < first[True].x - 0.02


def test_forgetting_follows_a_new_ground() -> None:
    rng = np.random.default_rng(3)
    model = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.99, prior_std=0.05)
    feed(model, np.full(1000, 3.0), rng, sigma=0.002)
    shifted = VirtualRobot(0.08, 0.0, 0.5)
    for _ in range(600):
        v_ox, v_oy, omega, v_r, v_l = turning_sample(shifted, 0.3, 0.9, rng, 0.002)
        var = 0.002**2 / omega**2
        model.update(3.0, omega, -v_oy, v_ox - 0.5 * (v_r + v_l), v_r - v_l, (var, var, var))
    x, _, tread = model.at(3.0)
    assert x == pytest.approx(0.08, abs=2e-3) and tread == pytest.approx(0.5, abs=5e-3)


def test_bad_plan_model_settings_are_refused() -> None:
    with pytest.raises(VtrackError, match="forgetting must lie in"):
        PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=1.5, prior_std=0.05)
    with pytest.raises(VtrackError, match="prior_std must be finite"):
        PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.99, prior_std=0.0)
    with pytest.raises(VtrackError, match="plan_lead_s must lie in"):
        PredictorConfig(plan_lead_s=-0.1)


def test_eq6_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(4)
    v_ox, v_oy, omega, v_r, v_l = 0.3, -0.02, 0.6, 0.39, 0.2
    a = np.array([[2e-6, 0.0, 0.0], [3e-7, 1.5e-6, 0.0], [1e-7, -2e-7, 4e-6]])
    cov = a @ a.T * 1e2  # a positive definite velocity covariance with correlations
    belt_var = 1e-6
    c = eq6_covariance(v_ox, v_oy, omega, v_r, v_l,
                       (cov[0, 0], cov[0, 1], cov[0, 2], cov[1, 1], cov[1, 2], cov[2, 2]), belt_var)
    n = 200_000
    vel = rng.multivariate_normal([v_ox, v_oy, omega], cov, n)
    belts = rng.normal(0.0, math.sqrt(belt_var), (n, 2)) + np.array([v_r, v_l])
    w = vel[:, 2]
    samples = np.column_stack([-vel[:, 1] / w, (2 * vel[:, 0] - belts[:, 0] - belts[:, 1]) / (2 * w),
                               (belts[:, 0] - belts[:, 1]) / w])
    mc = np.cov(samples.T)
    ours = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
    np.testing.assert_allclose(np.diag(ours), np.diag(mc), rtol=0.03)
    scale = np.sqrt(np.outer(np.diag(mc), np.diag(mc)))
    np.testing.assert_allclose(ours / scale, mc / scale, atol=0.01)  # the correlations
    # and the linearisation point is Eq. 6's own robot
    assert virtual_robot(v_ox, v_oy, omega, v_r, v_l).x == pytest.approx(np.median(samples[:, 0]), abs=1e-4)
    with pytest.raises(UnobservableError):
        eq6_covariance(v_ox, v_oy, 0.0, v_r, v_l, (1.0,) * 6, 0.0)


def test_plan_point_reads_the_curvature_now_and_ahead() -> None:
    trajectory = paths.circle(0.5, 0.3)
    assert curvature_of(trajectory.sample_tuple(5.0)) == pytest.approx(2.0, rel=1e-3)
    point = plan_point(trajectory, 0.0, 0.5, 0.05)  # the start ramp: v_min, curvature from omega / v
    assert isinstance(point, PlanPoint) and point.ahead == pytest.approx(2.0, rel=1e-3)


def test_the_plan_point_carries_the_virtual_target_the_controller_steers_to() -> None:
    trajectory, robot = paths.figure_eight(2.0, 0.3), VirtualRobot(0.05, -0.04, 0.36)
    assert plan_point(trajectory, 2.0, 0.5, 0.0).virtual is None
    for drift in (0.0, 0.02):
        target = virtual_target(trajectory, 2.5, robot, drift=drift)
        point = plan_point(trajectory, 2.0, 0.5, 0.0, (robot.x, robot.y), drift)
        assert point.virtual == (target.v, target.omega)
    assert point.ahead == curvature_of(trajectory.sample_tuple(2.5))
    assert plan_point(trajectory, 2.0, 0.5, 0.0, (robot.x, robot.y)).virtual != point.virtual  # drift: alpha


@pytest.mark.parametrize("t", [2.0, 4.0, 6.0, 8.0, 12.0])
def test_the_commanded_belt_curvature_is_the_controllers_feed_forward(t: float) -> None:
    """On the virtual target (no tracking error, so Kanayama adds nothing), the belts the real controller
    commands for a slipping robot turn at commanded_belt_curvature of the plan; kappa T' / B misses by
    more than 5 % where the figure-eight winds up or unwinds."""
    trajectory = paths.figure_eight(2.0, 0.3)
    robot = VirtualRobot(0.05, -0.04, 0.36)
    target, _, _ = target_values(trajectory, t, robot.x, robot.y, DEFAULT_DT_ALPHA, max_sin=None)
    dx, dy = rotate(target[2], robot.x, robot.y)
    pose = Pose2D(target[0] - dx, target[1] - dy, target[2])
    command = VirtualRobotController().command(trajectory, t, pose, robot).command
    assert not command.saturated
    measured = belt_curvature(command.right, command.left, GAUGE)
    plan = plan_point(trajectory, t, 0.0, 0.0, (robot.x, robot.y))
    assert commanded_belt_curvature(plan, robot.tread, GAUGE) == pytest.approx(measured, rel=1e-9)
    assert abs(plan.ahead * robot.tread / GAUGE - measured) > 0.05 * abs(measured)


def test_the_commanded_belt_curvature_without_slip_and_at_the_turns_centre() -> None:
    plan, straight = PlanPoint(0.0, 2.0, 0.3), PlanPoint(0.0, 0.0, 0.3, (0.3, 0.1))
    assert commanded_belt_curvature(plan, 0.4, GAUGE) == pytest.approx(2.0 * 0.4 / GAUGE)
    no_slip = plan_point(paths.circle(0.5, 0.3), 5.0, 0.0, 0.0, (0.0, 0.0))
    assert commanded_belt_curvature(no_slip, 0.4, GAUGE) == pytest.approx(2.0 * 0.4 / GAUGE, rel=1e-6)
    assert commanded_belt_curvature(straight, 0.4, GAUGE) == 0.0
    # the virtual centre beside the turn's centre (y_o' = 1 / kappa): V_o' = 0, the belts counter-rotate
    assert commanded_belt_curvature(PlanPoint(0.0, 2.0, 0.3, (0.0, 0.6)), 0.4, GAUGE) == math.inf
    assert commanded_belt_curvature(PlanPoint(0.0, -2.0, 0.3, (-0.01, -0.6)), 0.4, GAUGE) == -math.inf


def test_a_radius_table_seeds_the_model_by_path_curvature() -> None:
    table = RadiusTable.from_rows([(0.5, "ccw", VirtualRobot(0.02, -0.01, 0.4)),
                                   (0.5, "cw", VirtualRobot(0.02, 0.01, 0.4))])
    seed = table.by_path_curvature(GAUGE)
    # a 0.5 m belt turn drives the virtual centre on omega / V = (1 / 0.5) 0.25 / 0.4 = 1.25 1/m
    assert seed(1.25).tread == pytest.approx(0.4) and seed(-1.25).y == pytest.approx(0.01)
    model = PlanModel(seed, forgetting=0.99, prior_std=0.05)
    assert model.at(2.0)[0] == pytest.approx(0.02)


def test_the_predictor_gives_the_coming_turns_parameters_before_the_turn() -> None:
    """Driving straight, then a corner: with the plan the parameters of the corner are there at its start."""
    config = PredictorConfig(x_bound=0.2, y_bound=0.25, tread_bounds=(0.15, 1.5), plan_model=True,
                             plan_regressor="path", plan_combine="residual", plan_tread=False)
    predictor = SphereArPredictor(config, VirtualRobot(0.0, 0.0, GAUGE))
    rng = np.random.default_rng(5)
    corner = true_robot(3.0)
    for lap in range(6):  # learn the corner: a 2 s turn at kappa 3 after each straight
        for k in range(300):
            turning = k >= 100
            kappa = 3.0 if turning else 0.0
            predictor.set_plan(PlanPoint(kappa, 3.0 if k >= 95 else 0.0, 0.3))
            omega = 0.9 if turning else 0.0
            v_ox, v_oy, _, v_r, v_l = turning_sample(corner if turning else VirtualRobot(0.0, 0.0, GAUGE),
                                                     0.3, omega, rng, 0.002)
            robot = predictor.update(Motion(0.01 * (300 * lap + k), v_ox, v_oy, omega, v_l, v_r,
                                            (4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-6)))
            if lap == 5 and k == 99:  # the corner's plan has arrived, its motion not yet
                assert robot.tread == pytest.approx(corner.tread, abs=0.01)
                assert robot.x == pytest.approx(corner.x, abs=0.005)
    std = predictor.std
    assert std is not None and all(0.0 < s < 0.05 for s in std)


def test_belt_curvature_is_the_radius_tables_coordinate_and_bounded_for_a_spin() -> None:
    assert belt_curvature(0.3, 0.3, GAUGE) == 0.0
    # belts 0.35 and 0.25 m/s at B 0.25 m turn on R = B (v_r + v_l) / (2 (v_r - v_l)) = 0.75 m
    assert belt_curvature(0.35, 0.25, GAUGE) == pytest.approx(1.0 / 0.75)
    assert belt_curvature(0.25, 0.35, GAUGE) == pytest.approx(-1.0 / 0.75)
    assert belt_curvature(0.2, -0.2, GAUGE) == math.inf  # a spin, signed as the turn
    assert belt_curvature(-0.2, 0.2, GAUGE) == -math.inf
    model = PlanModel(true_robot, forgetting=0.99, prior_std=0.05, knots=BELT_KNOTS)
    assert model.at(math.inf) == model.at(BELT_KNOTS[-1]) and model.at(-math.inf) == model.at(-BELT_KNOTS[-1])
    assert belt_curvature(0.0, 0.0, GAUGE) == 0.0


def test_the_belts_regressor_learns_and_predicts_at_the_commanded_belts() -> None:
    """plan_regressor belts: seeded by the radius table at the belts' curvature, the turn's robot is there
    when the plan asks for the turn (kappa_b = kappa T' / B of Eq. 18's belts)."""
    table = RadiusTable.from_rows([(0.5, "ccw", VirtualRobot(0.03, -0.01, 0.4)),
                                   (0.5, "cw", VirtualRobot(0.03, 0.01, 0.4))])
    config = PredictorConfig(x_bound=0.2, y_bound=0.25, tread_bounds=(0.15, 1.5), plan_model=True,
                             plan_regressor="belts", plan_combine="residual", plan_tread=True)
    predictor = SphereArPredictor(config, VirtualRobot(0.0, 0.0, GAUGE), seed=table.at, gauge=GAUGE)
    # the path's 1.25 1/m at T' 0.4 asks the belts for 1.25 0.4 / 0.25 = 2 1/m: the table's 0.5 m radius
    predictor.set_plan(PlanPoint(0.0, 1.25, 0.3))
    robot = predictor.update(Motion(0.0, 0.3, 0.0, 0.0, 0.3, 0.3, (4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-6)))
    assert robot.x == pytest.approx(0.03, abs=0.002) and robot.tread == pytest.approx(0.4, abs=0.02)
    with pytest.raises(VtrackError, match="plan_regressor must be one of path, belts, got 'wheels'"):
        PredictorConfig(plan_regressor="wheels")
    with pytest.raises(VtrackError, match="plan_combine must be one of fusion, residual, alone, got 'sum'"):
        PredictorConfig(plan_combine="sum")


def _alternating_corners(config: PredictorConfig) -> tuple[VirtualRobot, SphereArPredictor]:
    """Straights between corners at curvature 1 and 3 in turn (their robots set by the belts' curvature);
    returns the prediction when the sixth corner's (3) plan has arrived, its motion not yet."""
    predictor = SphereArPredictor(config, VirtualRobot(0.0, 0.0, GAUGE), gauge=GAUGE)
    rng = np.random.default_rng(6)
    for lap in range(6):
        kappa = 3.0 if lap % 2 else 1.0
        for k in range(300):
            turning = k >= 100
            predictor.set_plan(PlanPoint(kappa if turning else 0.0, kappa if k >= 95 else 0.0, 0.3))
            omega = 0.3 * kappa if turning else 0.0
            robot = true_robot(kappa) if turning else VirtualRobot(0.0, 0.0, GAUGE)
            v_ox, v_oy, _, v_r, v_l = turning_sample(robot, 0.3, omega, rng, 0.002)
            robot = predictor.update(Motion(0.01 * (300 * lap + k), v_ox, v_oy, omega, v_l, v_r,
                                            (4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-6)))
            if lap == 5 and k == 99:
                return robot, predictor
    raise AssertionError("unreachable")


def test_plan_fusion_leads_with_the_model_where_it_explains_the_motion() -> None:
    """Fused with the paper's predictor, the plan model on the belts' curvature gives the coming corner's
    robot when the plan asks for it, where the paper's alone still holds the last corner's."""
    bounds = {"x_bound": 0.2, "y_bound": 0.25, "tread_bounds": (0.15, 1.5)}
    corner = true_robot(3.0)
    paper, _ = _alternating_corners(PredictorConfig(**bounds, plan_model=False))
    assert abs(paper.x - corner.x) > 0.015 and abs(paper.tread - corner.tread) > 0.04
    fused, predictor = _alternating_corners(PredictorConfig(
        **bounds, plan_model=True, plan_regressor="belts", plan_combine="fusion", plan_tread=True))
    assert fused.x == pytest.approx(corner.x, abs=0.005)
    assert fused.tread == pytest.approx(corner.tread, abs=0.01)
    std = predictor.std
    assert std is not None and all(0.0 < s < 0.05 for s in std)


def test_a_new_ground_reopens_the_fit_so_it_relearns_at_once_and_its_std_says_so() -> None:
    """After 10 s on one ground the fit is certain; a ground it has not learnt (x_o' 3 -> 8 cm) reopens
    its covariance within a few samples: the std widens, and the model is on the new ground within 0.3 s
    where forgetting alone (window 5 s) would take seconds."""
    rng = np.random.default_rng(9)
    model = PlanModel(VirtualRobot(0.0, 0.0, GAUGE), forgetting=0.998, prior_std=0.05)
    var = 0.002**2 / 0.9**2

    def drive(robot: VirtualRobot, n: int) -> None:
        for _ in range(n):
            v_ox, v_oy, omega, v_r, v_l = turning_sample(robot, 0.3, 0.9, rng, 0.002)
            model.update(3.0, omega, -v_oy, v_ox - 0.5 * (v_r + v_l), v_r - v_l, (var, var, var))

    drive(VirtualRobot(0.03, 0.0, 0.4), 1000)
    settled = model.std(3.0)[0]
    drive(VirtualRobot(0.08, 0.0, 0.5), 5)
    assert model.std(3.0)[0] > 5.0 * settled
    drive(VirtualRobot(0.08, 0.0, 0.5), 25)
    x, _, tread = model.at(3.0)
    assert x == pytest.approx(0.08, abs=3e-3) and tread == pytest.approx(0.5, abs=5e-3)
