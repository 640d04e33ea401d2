"""sim.scenarios: the scenarios are what the issue names, feasible for the bridge, and on their grounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.errors import SimConfigError
from sim.scenarios import BENCH_SCENARIOS, SCENARIO_NAMES, TIME_MARGIN_S, scenario
from vtrack.trajectory import TrajectoryLimits, check_feasible
from vtrack.vehicle import DEFAULT_VEHICLE

BRIDGE_X_O_BOUND = 0.1  # bridge/default.toml [trajectory] x_o_bound


def _grounds_along(name: str) -> list[str]:
    """The grounds met along the scenario's path, in order, without repeats."""
    s = scenario(name)
    a = s.trajectory().arrays()
    ground_map = s.ground_map()
    points = zip(a["x"], a["y"], strict=True)
    seen = [s.ground if ground_map is None else ground_map.at(x, y).name for x, y in points]
    return [g for i, g in enumerate(seen) if i == 0 or seen[i - 1] != g]


def test_the_issue_scenarios_and_the_demo_exist() -> None:
    assert set(BENCH_SCENARIOS) == {"circle", "figure-eight", "s-curve", "square", "slope"}
    assert set(SCENARIO_NAMES) == {*BENCH_SCENARIOS, "demo", "slalom", "weave", "lobes", "lawn-mower"}


def test_unknown_scenario_lists_the_valid_ones() -> None:
    with pytest.raises(SimConfigError, match="unknown scenario 'spiral'; valid scenarios: circle, figure-"):
        scenario("spiral")


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_trajectory_starts_where_the_crawler_starts_and_the_bridge_accepts_it(name: str) -> None:
    s = scenario(name)
    trajectory = s.trajectory()
    start = trajectory.start
    assert (start.x, start.y, start.theta) == pytest.approx((s.x0, s.y0, s.theta0), abs=1e-9)
    assert 0.0 < start.v <= 0.05  # the paper's V > 0, ramping up from a crawl
    check_feasible(trajectory, BRIDGE_X_O_BOUND)
    a = trajectory.arrays()
    limits = TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE)
    assert np.all(a["v"] <= limits.max_speed) and np.all(np.abs(a["omega"]) <= limits.max_yaw_rate)
    assert s.time_limit(trajectory) == pytest.approx(trajectory.duration + TIME_MARGIN_S)


def test_circle_is_one_lap_of_radius_one_at_0_3() -> None:
    a = scenario("circle").trajectory().arrays()
    radius = np.hypot(a["x"], a["y"] - 1.0)
    np.testing.assert_allclose(radius, 1.0, atol=1e-3)
    assert np.max(a["v"]) == pytest.approx(0.3)
    assert np.unwrap(a["theta"])[-1] == pytest.approx(2 * math.pi, abs=0.01)
    assert _grounds_along("circle") == ["concrete"]


def test_figure_eight_switches_turning_direction_on_sand_with_the_cog_forward() -> None:
    s = scenario("figure-eight")
    omega = s.trajectory().arrays()["omega"]
    assert omega.max() > 0.5 and omega.min() < -0.5
    assert s.ground == "dry_sand" and s.vehicle().cog_offset == pytest.approx(0.03)
    assert DEFAULT_VEHICLE.cog_offset == 0.0  # the bridge's vehicle does not know it


def test_s_curve_crosses_concrete_sand_and_grass() -> None:
    assert _grounds_along("s-curve") == ["concrete", "dry_sand", "grass"]


def test_square_has_tight_corners_at_0_4() -> None:
    a = scenario("square").trajectory().arrays()
    assert np.max(a["v"]) == pytest.approx(0.4)
    turning = np.abs(a["omega"]) > 1.0
    assert np.max(np.abs(a["omega"])) == pytest.approx(0.4 / 0.2, rel=0.02)  # 0.2 m radius at full speed
    corners = np.count_nonzero(np.diff(turning.astype(int)) == 1)
    assert corners == 3
    assert (a["x"][-1], a["y"][-1]) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_slope_is_a_straight_run_across_ten_degrees() -> None:
    s = scenario("slope")
    a = s.trajectory().arrays()
    assert s.slope_deg == 10.0
    np.testing.assert_allclose(a["y"], 0.0, atol=1e-12)
    np.testing.assert_allclose(a["omega"], 0.0, atol=1e-12)


def test_the_hard_suites_scenarios_alternate_tight_and_gentle_turns() -> None:
    """Slalom, lobes and lawn-mower: tight (4-5 1/m) and gentle turns both ways within one run; the weave's
    curvature swings +-3 1/m at 1.5 Hz."""
    for name, tight, gentle in (("slalom", 4.0, 1.0), ("lobes", 1 / 0.3, 1 / 0.7), ("lawn-mower", 5.0, 0.0)):
        a = scenario(name).trajectory().arrays()
        kappa = a["omega"] / a["v"]
        assert kappa.max() == pytest.approx(tight, rel=0.02) and kappa.min() <= -min(tight, 1.0) * 0.98
        if gentle:
            assert np.any(np.abs(np.abs(kappa) - gentle) < 0.01)
    a = scenario("weave").trajectory().arrays()
    kappa = a["omega"] / a["v"]
    assert np.abs(kappa).max() == pytest.approx(3.0, rel=0.01)
    assert np.count_nonzero(np.diff(np.sign(kappa[np.abs(kappa) > 0.5])) != 0) >= 20


def test_demo_crosses_from_concrete_onto_sand() -> None:
    s = scenario("demo")
    grounds = _grounds_along("demo")
    assert grounds[0] == "concrete" and "dry_sand" in grounds
    assert s.vehicle().cog_offset == pytest.approx(0.03)
