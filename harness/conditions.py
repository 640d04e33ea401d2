"""The robustness suite's conditions: a designed sample over the factors the method must survive.

A condition fixes the scenario's trajectory and everything around it that the vehicle service does not
know: the ground (uniform, or changing mid-run), the crawler (its vehicle config goes to the service
too), the centre of gravity, the sensor noise (1x, 2x, 4x the simulator's defaults), the drives' lag,
the localiser's true latency (the service stays configured for 40 ms) and a constant gyro yaw bias.
The full product of the levels is thousands of conditions; the suite runs a balanced design instead
(`robust_design`): every level of every factor appears equally often, and the pairs of levels of any
two factors are spread as evenly as column swaps can make them (a Latin-hypercube-like sample of
discrete levels, deterministic: Python's `random` under a fixed seed).
"""

from __future__ import annotations

import dataclasses
import itertools
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

from vtrack.errors import VtrackError
from vtrack.vehicle import VehicleParams

if TYPE_CHECKING:
    from bridge.config import BridgeConfig
    from sim.ground import GroundMap
    from sim.simulator import SimConfig

SERVICE_POSE_LATENCY_S = 0.04
"""The vehicle service's configured localiser latency in every condition (bridge/default.toml)."""
CRAWLER_NAMES = ("default", "large")
"""The crawlers: sim.crawlers' presets, the 0.25 m gauge miniature one and the 0.40 m gauge one; each
gets its own vehicle-service configuration (sim.crawlers.BRIDGE_CONFIGS)."""
CHANGE_GROUND = "concrete-to-sand"
"""The ground level that changes mid-run: concrete, then dry sand over part of the path."""
_CHANGE_BOXES: dict[str, tuple[float, float, float, float]] = {
    "figure-eight": (0.3, -50.0, 50.0, 50.0),  # the demo's map: sand under the first lobe
    "s-curve": (1.5, -50.0, 50.0, 50.0),  # sand from half-way along
    "square": (-50.0, 0.75, 50.0, 50.0),  # sand over the far half (second and third legs)
    "lobes": (-50.0, 0.3, 50.0, 50.0),  # sand over the tight lobe's far half: the ground changes mid-turn
    "slalom": (2.4, -50.0, 50.0, 50.0),  # sand from the middle of the third bend (a tight one)
    "lawn-mower": (1.3, -50.0, 50.0, 50.0),  # sand under the first U-turn, from its first corner
}
FACTORS: dict[str, tuple[Any, ...]] = {
    "scenario": ("figure-eight", "square", "s-curve"),
    "ground": ("concrete", "grass", "dry_sand", CHANGE_GROUND),
    "plant": ("wong", "table"),
    "crawler": CRAWLER_NAMES,
    "cog_offset": (0.0, 0.03),
    "noise_scale": (1.0, 2.0, 4.0),
    "drive_lag_s": (0.02, 0.05, 0.10),
    "pose_latency_s": (0.0, 0.04, 0.08),
    "gyro_bias": (0.0, 0.005),
}
"""Each factor's levels (SI units)."""
DESIGN_SIZE = 48
"""Conditions in the robust design (every factor's level count divides it)."""
DESIGN_SEED = 12
"""Seed of the design's construction (Python's `random`, stable across versions)."""


@dataclass(frozen=True, slots=True)
class Condition:
    """One condition of the suite (plain values: it crosses to worker processes)."""

    name: str
    scenario: str
    ground: str = "concrete"
    plant: str = "wong"
    plant_table: str | None = None  # the table plant's table (sim/plants/), None: the default one
    crawler: str = "default"
    cog_offset: float = 0.0  # m, + forward
    noise_scale: float = 1.0  # times the simulator's default sensor noise
    drive_lag_s: float = 0.03  # first-order lag of each drive's setpoint
    pose_latency_s: float = SERVICE_POSE_LATENCY_S  # the localiser's true latency
    gyro_bias: float = 0.0  # rad/s, constant yaw-rate bias of the gyro

    def fields(self) -> dict[str, Any]:
        """The condition as JSON-ready fields."""
        return dataclasses.asdict(self)

    def vehicle(self) -> VehicleParams:
        """The true crawler (with its CoG offset, which only the simulator knows)."""
        from sim.crawlers import CRAWLERS

        return dataclasses.replace(CRAWLERS[self.crawler][0], cog_offset=self.cog_offset)

    def ground_map(self) -> GroundMap:
        from sim.ground import GroundMap, Region, ground_preset

        if self.ground != CHANGE_GROUND:
            return GroundMap.uniform(self.ground)
        box = _CHANGE_BOXES.get(self.scenario)
        if box is None:
            raise VtrackError(f"no mid-run ground change is defined for scenario {self.scenario!r}")
        return GroundMap(
            ground_preset("concrete"),
            (Region.box(ground_preset("dry_sand"), *box, name="dry sand, mid-run"),),
        )

    def sim_config(self, seed: int) -> SimConfig:
        """The simulator's configuration of this condition under `seed`."""
        from sim.crawlers import CRAWLERS
        from sim.sensors import SensorNoise
        from sim.simulator import SimConfig

        base = SensorNoise()
        k = self.noise_scale
        noise = dataclasses.replace(
            base,
            belt_speed=k * base.belt_speed,
            gyro_density=k * base.gyro_density,
            gyro_bias=0.0,
            gyro_bias_walk=k * base.gyro_bias_walk,
            accel_density=k * base.accel_density,
            accel_bias=k * base.accel_bias,
            accel_bias_walk=k * base.accel_bias_walk,
            ground_speed=k * base.ground_speed,
            pose_xy=k * base.pose_xy,
            pose_theta=k * base.pose_theta,
            pose_latency=self.pose_latency_s,
            gyro_bias_z=self.gyro_bias,
        )
        drive = dataclasses.replace(CRAWLERS[self.crawler][1], lag_tau=self.drive_lag_s)
        return SimConfig(vehicle=self.vehicle(), ground_map=self.ground_map(), seed=seed, noise=noise,
                         drive=drive, plant=self.plant, plant_table=self.plant_table)

    def bridge_config(self) -> BridgeConfig:
        """The vehicle service's configuration: the defaults, with this crawler's vehicle file laid over."""
        return _bridge_config(self.crawler)


@cache
def _bridge_config(crawler: str) -> BridgeConfig:
    from bridge.config import default_config, load_config
    from sim.crawlers import BRIDGE_CONFIGS

    path = BRIDGE_CONFIGS[crawler]
    config = default_config() if path is None else load_config(path)
    return dataclasses.replace(config, sensors=dataclasses.replace(config.sensors,
                                                                   pose_latency_s=SERVICE_POSE_LATENCY_S))


STEEP_TABLE = "steep"
"""The plant table whose slips grow steeply with the turn rate (sim/plants/steep.csv)."""
HARD_CONDITIONS: tuple[Condition, ...] = (
    Condition("h01", "lobes", plant="table", plant_table=STEEP_TABLE, crawler="large", noise_scale=4.0),
    Condition("h02", "lobes", "dry_sand", plant="table", plant_table=STEEP_TABLE, noise_scale=4.0),
    Condition("h03", "lobes", "grass", plant="table", plant_table=STEEP_TABLE, noise_scale=3.0),
    Condition("h04", "lobes", "grass", plant="table", plant_table=STEEP_TABLE, noise_scale=4.0),
    Condition("h05", "lobes", "packed_dirt", plant="table", plant_table=STEEP_TABLE, noise_scale=4.0),
    Condition("h06", "lobes", CHANGE_GROUND, plant="table", plant_table=STEEP_TABLE, noise_scale=4.0),
    Condition("h07", "figure-eight", "dry_sand", plant="table", plant_table=STEEP_TABLE, noise_scale=4.0),
    Condition("h08", "figure-eight", plant="table", plant_table=STEEP_TABLE, crawler="large",
              noise_scale=4.0),
)
"""The hard suite: conditions measured to have the oracle far ahead of ekf-icr (<= 0.6x over 3 seeds; the
suite's table shows the gap; the lobes on concrete at 3x noise, 0.44 with one seed, 0.65 with three, was
dropped). The parameters move fast there: the steep table's
slips change with every change of curvature (a 0.3 m and a 0.7 m lobe in turn; the lemniscate's smooth
sweep), and the sensors are noisy (3-4x the simulator's defaults), so that following the parameters from
the measured motion alone is either slow or noisy. Measured and refused (oracle / ekf-icr 0.65-1.3, one seed):
the steep table without noise on every scenario (figure-eight, slalom, lobes, lawn-mower, weave, square),
the Wong plant on slaloms and lobes, the 0.40 m crawler alone, the ground changing mid-turn without noise,
a 100 ms drive lag, slaloms and lawn-mowers with noise (docs/benchmark.md, "The hard suite")."""


def calibration_condition(crawler: str) -> Condition:
    """The fixed controller's calibration for `crawler`: the calibration figure-eight on concrete with
    the simulator's defaults."""
    return Condition(f"calibration-{crawler}", "calibration", crawler=crawler)


def _imbalance(columns: Sequence[Sequence[int]], levels: Sequence[int], i: int, j: int) -> float:
    """Squared deviation of factor pair (i, j)'s level-pair counts from even."""
    counts: dict[tuple[int, int], int] = {}
    for a, b in zip(columns[i], columns[j], strict=True):
        counts[a, b] = counts.get((a, b), 0) + 1
    expected = len(columns[i]) / (levels[i] * levels[j])
    cells = levels[i] * levels[j]
    return sum((c - expected) ** 2 for c in counts.values()) + (cells - len(counts)) * expected**2


def balanced_design(levels: Sequence[int], size: int, seed: int, swaps: int = 4000) -> list[tuple[int, ...]]:
    """`size` rows of level indices, each column balanced (every level size/levels times), pairs of
    columns as even as random swaps within a column make them (deterministic under `seed`)."""
    for n in levels:
        if n < 1 or size % n:
            raise VtrackError(f"design size {size} is not a multiple of a factor's {n} levels")
    rng = random.Random(seed)
    columns = []
    for n in levels:
        column = [k % n for k in range(size)]
        rng.shuffle(column)
        columns.append(column)
    pairs = {
        c: [p for p in itertools.combinations(range(len(levels)), 2) if c in p] for c in range(len(levels))
    }
    for _ in range(swaps):
        c = rng.randrange(len(levels))
        if levels[c] == 1:
            continue
        a, b = rng.randrange(size), rng.randrange(size)
        column = columns[c]
        if column[a] == column[b]:
            continue
        before = sum(_imbalance(columns, levels, *p) for p in pairs[c])
        column[a], column[b] = column[b], column[a]
        if sum(_imbalance(columns, levels, *p) for p in pairs[c]) > before:
            column[a], column[b] = column[b], column[a]  # worse: undo
    return [tuple(row) for row in zip(*columns, strict=True)]


@cache
def robust_design(
    factors: tuple[tuple[str, tuple[Any, ...]], ...] = tuple(FACTORS.items()),
    size: int = DESIGN_SIZE,
    seed: int = DESIGN_SEED,
) -> tuple[Condition, ...]:
    """The robust suite's conditions r01..rNN (see the module docstring)."""
    names = [name for name, _ in factors]
    rows = balanced_design([len(levels) for _, levels in factors], size, seed)
    width = len(str(size))
    return tuple(
        Condition(
            f"r{k + 1:0{width}d}",
            **{name: factors[i][1][level] for i, (name, level) in enumerate(zip(names, row, strict=True))},
        )
        for k, row in enumerate(rows)
    )


def design_balance(
    conditions: Sequence[Condition], factors: Mapping[str, tuple[Any, ...]] = FACTORS
) -> dict[str, dict[str, int]]:
    """How often each level of each factor appears (for the report and the tests)."""
    return {
        name: {str(level): sum(getattr(c, name) == level for c in conditions) for level in levels}
        for name, levels in factors.items()
    }
