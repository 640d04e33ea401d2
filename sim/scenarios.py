"""The benchmark's and the demo's scenarios as data: trajectory, ground, centre of gravity, slope, start.

Every scenario slips in the simulator: turning on firm ground expands the virtual tread beyond the gauge,
sand and grass shift the tracks' centres of rotation further, a forward centre of gravity moves x_o'
forward and a lateral slope drags the body sideways. Trajectories start at the origin with heading 0,
where the crawler starts, so a run measures tracking, not the approach to the path.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sim.crawlers import CRAWLERS
from sim.drives import DriveParams
from sim.errors import SimConfigError
from sim.ground import GroundMap
from vtrack import paths
from vtrack.trajectory import Trajectory, TrajectoryLimits
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams

if TYPE_CHECKING:
    from sim.simulator import SimConfig

SPEED = 0.3
"""Cruise speed of the curved scenarios (m/s), the paper's walking-pace regime for a miniature crawler."""
TIME_MARGIN_S = 3.0
"""Simulated time allowed beyond the trajectory's end before a run counts as not completed (s)."""


def _circle() -> Trajectory:
    return paths.circle(1.0, SPEED, laps=1.0)


def _figure_eight() -> Trajectory:
    return paths.figure_eight(2.0, SPEED)


def _s_curve() -> Trajectory:
    return paths.s_curve(3.0, 1.0, SPEED)


def _square() -> Trajectory:
    corners = [(0.0, 0.0), (1.5, 0.0), (1.5, 1.5), (0.0, 1.5), (0.0, 0.0)]
    # min_radius 0.2 m: tight corners at full speed (yaw rate 2 rad/s), yet above the bridge's bound on
    # |x_o'| (0.1 m), so the altered heading of paper Eq. 11 exists in every corner.
    return paths.through_waypoints(corners, 0.4, TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE),
                                   min_radius=0.2)


def _slope_line() -> Trajectory:
    return paths.line(3.0, SPEED)


def _bend(sign: float, curvature: float, turn: float, ramp: float = 0.15) -> list[tuple[float, float]]:
    """A bend turning by `turn` rad at `curvature`, entered and left through `ramp` m clothoids
    (v^2 curvature / ramp <= 2.9 rad/s^2 at 0.3 m/s up to 4.8 1/m)."""
    return [(ramp, sign * curvature), (turn / curvature - ramp, sign * curvature), (ramp, 0.0)]


def _slalom() -> Trajectory:
    """Tight (0.25 m) and gentle (1 m) bends of 90 deg in alternation, turning left and right."""
    half, full = 0.25 * 3.14159, 0.5 * 3.14159
    pieces = [(0.2, 0.0), *_bend(1.0, 4.0, half)]
    for k, (sign, curvature) in enumerate(((-1.0, 1.0), (1.0, 4.0), (-1.0, 1.0), (1.0, 4.0), (-1.0, 1.0))):
        pieces += _bend(sign, curvature, half if k == 4 else full)
    return paths.from_curvature(pieces, SPEED)


def _weave() -> Trajectory:
    """Curvature swinging +-3 1/m every 0.4 m (1.3 s at 0.3 m/s): |kappa|, and with it the parameters,
    changes at 1.5 Hz, faster than a filter of the measured motion follows."""
    wavelength, pieces = 0.4, [(0.2, 0.0)]
    for k in range(1, 14 * 8 + 1):  # 14 periods, 8 linear pieces each (a sampled sine)
        pieces.append((wavelength / 8, 3.0 * math.sin(2.0 * math.pi * k / 8) if k < 14 * 8 else 0.0))
    return paths.from_curvature(pieces, SPEED)


def _lobes() -> Trajectory:
    """A figure-eight with unequal lobes: a 0.3 m circle to the left, then a 0.7 m circle to the right."""
    two_pi = 2.0 * 3.141592653589793
    return paths.from_curvature([(0.2, 0.0), *_bend(1.0, 1 / 0.3, two_pi), *_bend(-1.0, 1 / 0.7, two_pi)],
                                SPEED)


def _lawn_mower() -> Trajectory:
    """Three 1.5 m passes joined by U-turns of two tight (0.2 m) corners 0.8 m apart at 0.4 m/s."""
    points = [(0.0, 0.0), (1.5, 0.0), (1.5, 0.8), (0.0, 0.8), (0.0, 1.6), (1.5, 1.6)]
    return paths.through_waypoints(points, 0.4, TrajectoryLimits.from_vehicle(DEFAULT_VEHICLE),
                                   min_radius=0.2)


@dataclass(frozen=True, slots=True)
class Scenario:
    """One scenario. The ground is `ground_map` when given, else the uniform preset `ground`."""

    name: str
    description: str
    make_trajectory: Callable[[], Trajectory]
    ground: str = "concrete"
    make_ground_map: Callable[[], GroundMap] | None = None
    cog_offset: float = 0.0  # longitudinal centre-of-gravity offset, + forward (m)
    slope_deg: float = 0.0  # lateral slope, falling towards world -y (deg)
    x0: float = 0.0
    y0: float = 0.0
    theta0: float = 0.0

    def trajectory(self) -> Trajectory:
        """The desired trajectory of the vehicle centre, world frame, t from 0."""
        return self.make_trajectory()

    def time_limit(self, trajectory: Trajectory | None = None) -> float:
        """Simulated seconds a run may take after the upload: the trajectory's duration plus a margin."""
        return (trajectory or self.trajectory()).duration + TIME_MARGIN_S

    def vehicle(self, crawler: str = "default") -> VehicleParams:
        """The crawler of this scenario (the true one: only the simulator knows the CoG offset)."""
        return dataclasses.replace(_crawler(crawler)[0], cog_offset=self.cog_offset)

    def ground_map(self) -> GroundMap | None:
        """The scenario's ground map, or None for uniform ground."""
        return None if self.make_ground_map is None else self.make_ground_map()

    def sim_config(self, seed: int, *, plant: str = "wong", plant_table: str | Path | None = None,
                   crawler: str = "default") -> SimConfig:
        """The simulator's configuration for this scenario under `seed`, on the plant family `plant`
        ("wong" or "table" with `plant_table`) and the crawler preset `crawler` (sim.crawlers: "default"
        or "large"). Imports the simulator late: numba loads with it."""
        from sim.simulator import SimConfig

        return SimConfig(vehicle=self.vehicle(crawler), drive=_crawler(crawler)[1], ground=self.ground,
                         ground_map=self.ground_map(), slope_deg=self.slope_deg, seed=seed, x0=self.x0,
                         y0=self.y0, theta0=self.theta0, plant=plant, plant_table=plant_table)


def _crawler(name: str) -> tuple[VehicleParams, DriveParams]:
    try:
        return CRAWLERS[name]
    except KeyError:
        raise SimConfigError(f"unknown crawler {name!r}; valid crawlers: {', '.join(CRAWLERS)}") from None


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("circle", "one lap of a 1 m radius circle at 0.3 m/s on concrete", _circle),
        Scenario("figure-eight", "a 2 m figure-eight at 0.3 m/s on dry sand, CoG 0.03 m forward",
                 _figure_eight, ground="dry_sand", cog_offset=0.03),
        Scenario("s-curve", "a 1 m lane change over 3 m at 0.3 m/s across concrete, sand and grass",
                 _s_curve, make_ground_map=lambda: GroundMap.load("concrete_sand_grass")),
        Scenario("square", "a 1.5 m waypoint square at 0.4 m/s, 0.2 m corner radius, on packed dirt",
                 _square, ground="packed_dirt"),
        Scenario("slope", "a 3 m straight run at 0.3 m/s across a 10 deg lateral slope of grass",
                 _slope_line, ground="grass", slope_deg=10.0),
        Scenario("demo", "a 2 m figure-eight at 0.3 m/s from concrete onto sand, CoG 0.03 m forward",
                 _figure_eight, make_ground_map=lambda: GroundMap.load("concrete_to_sand"), cog_offset=0.03),
        Scenario("slalom", "tight and gentle 90 deg bends in alternation at 0.3 m/s on concrete", _slalom),
        Scenario("weave", "curvature swinging +-3 1/m at 1.5 Hz (0.4 m wavelength) at 0.3 m/s on concrete",
                 _weave),
        Scenario("lobes", "a figure-eight of a 0.3 m and a 0.7 m lobe at 0.3 m/s on concrete", _lobes),
        Scenario("lawn-mower", "three 1.5 m passes joined by tight U-turns at 0.4 m/s on concrete",
                 _lawn_mower),
    )
}
SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)
CALIBRATION = Scenario("calibration", "the 2 m figure-eight at 0.3 m/s on concrete, for identifying the "
                       "fixed controller's constant parameters (turns both ways)", _figure_eight)
BENCH_SCENARIOS: tuple[str, ...] = ("circle", "figure-eight", "s-curve", "square", "slope")
"""The issue's five scenarios, the bench's default grid (the demo's scenario is the sixth)."""


def scenario(name: str) -> Scenario:
    """The scenario called `name`; unknown names list the valid ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise SimConfigError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIO_NAMES)}") \
            from None
