"""The simulated crawler: physics, drives, firmware, sensors and faults behind one frame interface.

`Simulator(config)` is stepped by its caller: `run_until(t)` advances the physics in fixed steps and
returns every frame that fell due, stamped with its simulation time; `receive(frame)` hands the
firmware a frame from the bus at the current time. No threads and no clocks, so a run is
deterministic under the seed: the vehicle service's lockstep mode and `vtrack-sim` (which paces it by
the wall clock) drive this same object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from firmware_protocol.codec import RATES_HZ
from firmware_protocol.messages import (
    CrawlerState,
    CrawlerStatus,
    ImuAccel,
    ImuGyro,
    OdomPose,
    OdomVelocity,
    TrackPositions,
    TrackSpeeds,
)
from sim import physics as ph
from sim.battery import Battery
from sim.drives import DriveParams
from sim.errors import SimConfigError
from sim.faults import FAULT_TYPES, Fault, FaultInjector
from sim.firmware import FirmwareParams, SensorInputs
from sim.firmware_choice import FIRMWARE_CHOICES, open_firmware
from sim.ground import GroundMap, ground_preset
from sim.physics import ContactParams, Physics
from sim.plant_table import DEFAULT_PLANT_TABLE, PLANTS, PlantTable, load_plant_table
from sim.sensors import SensorNoise, Sensors
from sim.table_plant import TablePlant
from sim.truth import TruthSample, true_virtual_robot
from vtrack.geometry import wrap_angle
from vtrack.kinematics import Motion
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams

_SENT = (TrackSpeeds, TrackPositions, ImuGyro, ImuAccel, OdomVelocity, OdomPose, CrawlerStatus)


@dataclass(frozen=True)
class SimConfig:
    """Everything a run depends on. `ground_map`, when given, replaces the uniform `ground`; the
    slope is fixed in the world, falling towards world -y. `plant` picks the family ("wong" or
    "table"); the table plant reads `plant_table` (a CSV path or a packaged name, default
    DEFAULT_PLANT_TABLE), which must have rows for every ground of the map. Validated on construction."""

    vehicle: VehicleParams = DEFAULT_VEHICLE
    ground: str = "concrete"
    ground_map: GroundMap | None = None
    slope_deg: float = 0.0
    seed: int = 0
    x0: float = 0.0
    y0: float = 0.0
    theta0: float = 0.0
    physics_rate_hz: float = 1000.0
    substeps: int = 2  # implicit substeps per physics step (2 kHz at the default rate)
    noise: SensorNoise = field(default_factory=SensorNoise)
    faults: tuple[Fault, ...] = ()
    cog_height: float = 0.08  # m above ground
    drive: DriveParams = field(default_factory=DriveParams)
    firmware: FirmwareParams = field(default_factory=FirmwareParams)
    contact: ContactParams = field(default_factory=ContactParams)
    plant: str = "wong"
    plant_table: str | Path | None = None
    firmware_core: str = "auto"  # "c", "python" or "auto" (sim/firmware_choice.py's open_firmware)

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", tuple(self.faults))
        if self.firmware_core not in FIRMWARE_CHOICES:
            raise SimConfigError(f"firmware_core must be one of {', '.join(FIRMWARE_CHOICES)}, got "
                                 f"{self.firmware_core!r}")
        ground_preset(self.ground)
        if not isinstance(self.vehicle, VehicleParams):
            raise SimConfigError(f"vehicle must be a VehicleParams, got {self.vehicle!r}")
        if self.ground_map is not None and not isinstance(self.ground_map, GroundMap):
            raise SimConfigError(f"ground_map must be a GroundMap, got {self.ground_map!r}")
        if not (math.isfinite(self.slope_deg) and abs(self.slope_deg) <= 35.0):
            raise SimConfigError(f"slope_deg must be within +-35 degrees, got {self.slope_deg!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise SimConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        for name in ("x0", "y0", "theta0"):
            if not math.isfinite(getattr(self, name)):
                raise SimConfigError(f"{name} must be finite, got {getattr(self, name)!r}")
        if abs(self.x0) > 1000.0 or abs(self.y0) > 1000.0:
            raise SimConfigError("x0 and y0 must lie within +-1000 m (the localiser's range)")
        rate = self.physics_rate_hz
        if not (math.isfinite(rate) and rate >= 1000.0 and rate == int(rate)
                and all(rate % hz == 0 for hz in (RATES_HZ[m] for m in _SENT))):
            raise SimConfigError(f"physics_rate_hz must be an integer >= 1000 that every sensor rate divides "
                                 f"(a multiple of 200), got {rate!r}")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 64):
            raise SimConfigError(f"substeps must be an integer 1..64, got {self.substeps!r}")
        if not (math.isfinite(self.cog_height) and 0.0 <= self.cog_height <= 0.5):
            raise SimConfigError(f"cog_height must be in [0, 0.5] m, got {self.cog_height!r}")
        if not (isinstance(self.contact.elements, int) and 4 <= self.contact.elements <= 64):
            raise SimConfigError(f"contact elements must be an integer 4..64, got {self.contact.elements!r}")
        if not (self.contact.v_floor > 0.0 and self.contact.v_eps > 0.0):
            raise SimConfigError("contact v_floor and v_eps must be > 0")
        for fault in self.faults:
            if not isinstance(fault, FAULT_TYPES):
                raise SimConfigError(f"not a fault specification: {fault!r}")
        if self.plant not in PLANTS:
            raise SimConfigError(f"unknown plant {self.plant!r}; valid plants: {', '.join(PLANTS)}")
        if self.plant == "table":
            if self.slope_deg != 0.0:
                raise SimConfigError("the table plant has no slope model: use plant 'wong' on a slope")
            table = self.table()
            layout = self.ground_layout()
            for ground in (layout.default, *(r.ground for r in layout.regions)):
                table.ground(ground.name)
        elif self.plant_table is not None:
            raise SimConfigError("plant_table is for the table plant (plant='table')")

    def table(self) -> PlantTable:
        """The table plant's table for this vehicle's gauge (loaded once per file and gauge)."""
        return load_plant_table(self.plant_table or DEFAULT_PLANT_TABLE, self.vehicle.gauge)

    def ground_layout(self) -> GroundMap:
        """The ground map of the run (the uniform preset `ground` when no map is given)."""
        return self.ground_map if self.ground_map is not None else GroundMap.uniform(self.ground)


class Simulator:
    """The crawler on the bus, stepped by its caller (see the module docstring)."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        vehicle = config.vehicle
        self._rate = int(config.physics_rate_hz)
        sensor_seed, fault_seed = np.random.SeedSequence(config.seed).spawn(2)
        self._latency = round(config.noise.pose_latency * self._rate)
        plant_args = (vehicle, config.drive, config.contact)
        plant_kwargs = dict(cog_height=config.cog_height, slope_rad=math.radians(config.slope_deg),
                            dt=1.0 / self._rate, substeps=config.substeps, x0=config.x0, y0=config.y0,
                            theta0=config.theta0, ring_size=self._latency + 512)
        physics = Physics(*plant_args, **plant_kwargs) if config.plant == "wong" else \
            TablePlant(config.table(), *plant_args, **plant_kwargs)
        self.physics = physics
        self.firmware = open_firmware(config.firmware_core, vehicle, config.firmware)
        self.battery = Battery(config.firmware)
        self._io = SensorInputs(pose_valid=1)  # the readings the firmware core gets (fw_sensors_t)
        self.sensors = Sensors(config.noise, np.random.default_rng(sensor_seed),
                               ticks_per_metre=vehicle.ticks_per_metre,
                               slope_rad=math.radians(config.slope_deg))
        self.faults = FaultInjector(config.faults, np.random.default_rng(fault_seed))
        self._map = config.ground_layout()
        self._half_gauge = vehicle.gauge / 2
        self._periods = {m: round(self._rate / RATES_HZ[m]) for m in _SENT}
        self._tick = math.gcd(*self._periods.values())
        self._pending: list[can.Message] = []
        self._event_step: int | None = None  # next step at which firmware or faults change by themselves
        self._set_ground()
        physics.advance(0)  # loads (or compiles) the numba core now, not in the first step
        self._update_firmware(0.0)
        self._pending.extend(self.firmware.frames_due(0.0, self._io))

    # --- the caller's interface -----------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulation time (s) since start."""
        return self.physics.steps / self._rate

    @property
    def firmware_state(self) -> CrawlerState:
        return self.firmware.state

    @property
    def rejected_commands(self) -> int:
        """MotorCommand frames refused so far (CrawlerStatus carries this modulo 2^16)."""
        return self.firmware.rejected

    def run_until(self, t_end: float) -> list[can.Message]:
        """Advance to t_end (rounded down to a physics step) and return the frames that fell due, in time
        order, each stamped with its simulation time. A t_end in the past does nothing."""
        if not math.isfinite(t_end):
            raise SimConfigError(f"run_until needs a finite time, got {t_end!r}")
        t_from = self.t
        target = math.floor(t_end * self._rate + 1e-6)
        frames, self._pending = self._pending, []
        physics = self.physics
        rate = self._rate
        while physics.steps < target:
            k = physics.steps
            if self._event_step is None or self._event_step <= k:
                self._event_step = self._next_event_step(k)
            nxt = min(target, (k // self._tick + 1) * self._tick, self._event_step)
            self._set_ground()
            cmd = self.firmware.drive_command()
            physics.set_drives(cmd.left, cmd.right, cmd.rate, cmd.left_on, cmd.right_on)
            physics.advance(nxt - k)
            s = physics.state.tolist()  # Python floats: numpy scalar arithmetic is slow
            self.battery.draw((nxt - k) / rate, abs(s[ph.FML] * s[ph.VBL]) + abs(s[ph.FMR] * s[ph.VBR]))
            t = nxt / rate
            self._sample(nxt)
            if self._update_firmware(t):
                self._event_step = None
            frames.extend(self.firmware.frames_due(t, self._io))
        return self.faults.apply(frames, t_from, self.t)

    def receive(self, msg: can.Message) -> None:
        """A frame from the bus reaches the firmware now; malformed frames are counted, never raised."""
        self.firmware.receive(self.t, msg)
        self._event_step = None  # an accepted command moves the timeout deadline
        self._update_now()

    def inject(self, fault: Fault) -> None:
        """Add a fault (absolute simulation times; a window that has begun acts from now)."""
        self.faults.add(fault)
        self._event_step = None
        self._update_now()

    def truth(self) -> TruthSample:
        s = self.physics.state.tolist()
        ground = self._map.at(s[ph.X], s[ph.Y]).name
        return TruthSample(self.t, s[ph.X], s[ph.Y], wrap_angle(s[ph.TH]), s[ph.VX], s[ph.VY], s[ph.WZ],
                           s[ph.VBL], s[ph.VBR], *_virtual_robot_of(s), ground)

    def true_virtual_robot(self) -> tuple[float, float, float]:
        """The true instantaneous (x_o', y_o', T') now: paper Eq. 6 on the true motion (NaN while
        |w| < sim.truth.OMEGA_MIN, where the virtual centre is unobservable)."""
        return _virtual_robot_of(self.physics.state.tolist())

    def true_yaw_rate(self) -> float:
        """True yaw rate now (rad/s)."""
        return float(self.physics.state[ph.WZ])

    def true_pose(self) -> tuple[float, float, float]:
        """True (x, y, theta) of the vehicle centre now: the part of `truth()` a lockstep run keeps."""
        x, y, th = self.physics.state[ph.X:ph.TH + 1].tolist()
        return x, y, wrap_angle(th)

    def true_motion(self) -> Motion:
        """True body velocity of the vehicle centre and belt speeds now (for the oracle, paper Eq. 6)."""
        s = self.physics.state
        return Motion(self.t, float(s[ph.VX]), float(s[ph.VY]), float(s[ph.WZ]), float(s[ph.VBL]),
                      float(s[ph.VBR]))

    # --- internals ------------------------------------------------------------------------------------------

    def _next_event_step(self, k: int) -> int:
        """First step after k at which the firmware's state can change by itself or a fault begins/ends
        (k + a sensor tick when there is none: recomputed then)."""
        times = self.faults.edges()
        deadline = self.firmware.next_deadline()
        if deadline is not None:
            times.append(deadline)
        steps = [math.ceil(t * self._rate - 1e-6) for t in times]
        return min((s for s in steps if s > k), default=k + self._tick)

    def _set_ground(self) -> None:
        """The ground under each track's centre (a track lies on one ground at a time)."""
        ground_map = self._map
        if not ground_map.regions:
            self.physics.set_ground(ground_map.default, ground_map.default)
            return
        x, y, th = self.physics.state[ph.X:ph.TH + 1].tolist()
        dx = -math.sin(th) * self._half_gauge
        dy = math.cos(th) * self._half_gauge
        self.physics.set_ground(ground_map.at(x + dx, y + dy), ground_map.at(x - dx, y - dy))

    def _update_firmware(self, t: float) -> bool:
        """fw_tick at t with the fault inputs and battery now; True if the state or fault bits changed."""
        io = self._io
        estop, motors = self.faults.firmware_faults(t)
        io.estop, io.faults, io.battery_v = estop, motors, self.battery.voltage()
        return self.firmware.update(t, io)

    def _update_now(self) -> None:
        """Tick the firmware between physics steps (a frame or a fault arrived); a status on change."""
        self._update_firmware(self.t)
        self._pending.extend(self.firmware.frames_due(self.t, self._io))

    def _sample(self, step: int) -> None:
        """Read the sensors due at `step` (state after that step) into the firmware's inputs."""
        periods = self._periods
        s = self.physics.row(step).tolist()  # Python floats: numpy scalars slow the per-frame arithmetic
        sensors = self.sensors
        io = self._io
        if step % periods[TrackSpeeds] == 0:
            m = sensors.track_speeds(s)
            io.belt_left_mps, io.belt_right_mps = m.left_speed, m.right_speed
        if step % periods[TrackPositions] == 0:
            p = sensors.track_positions(s)
            io.ticks_left, io.ticks_right = p.left_ticks, p.right_ticks
        if step % periods[ImuGyro] == 0:
            g = sensors.gyro(s, RATES_HZ[ImuGyro])
            io.gyro_radps[:] = (g.rate_x, g.rate_y, g.rate_z)
        if step % periods[ImuAccel] == 0:
            a = sensors.accel(s, RATES_HZ[ImuAccel])
            io.accel_mps2[:] = (a.accel_x, a.accel_y, a.accel_z)
        if step % periods[OdomVelocity] == 0:
            v = sensors.ground_velocity(s)
            io.ground_vx_mps, io.ground_vy_mps, io.ground_quality = v.vx, v.vy, round(v.quality)
        if step % periods[OdomPose] == 0:
            pose = sensors.pose(self.physics.row(max(0, step - self._latency)).tolist())
            io.pose_x_m, io.pose_y_m, io.pose_theta_rad = pose.x, pose.y, pose.theta


def _virtual_robot_of(s: list[float]) -> tuple[float, float, float]:
    """sim.truth.true_virtual_robot of a plant state (Physics.state as Python floats)."""
    return true_virtual_robot(s[ph.VX], s[ph.VY], s[ph.WZ], s[ph.VBL], s[ph.VBR])
