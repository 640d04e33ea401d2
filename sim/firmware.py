"""The crawler firmware in the simulator: one interface (`Firmware`) over two cores that behave alike.

The core is either the C that goes on the microcontroller (firmware_protocol/c/crawler_fw.c, loaded
from the shared library the Makefile builds, sim/firmware_c.py) or `ReferenceCore`, the same logic in
Python, bit for bit: it computes in float32 wherever the C does (the sensor readings and setpoints
pass through the C struct's floats), so both give the same frames, states and setpoints. The
obligations under the CAN contract (docs/protocol.md, docs/firmware.md):
- A MotorCommand is accepted only with the right length, a valid CRC, values in range and a counter
  different from the last accepted one; every refused MotorCommand frame (bad CRC, length or value,
  repeated counter, remote or error frame on its ID) is counted in RejectedCommands (16 bits, wrapping).
- No accepted MotorCommand for `command_timeout` (200 ms): ramp to standstill at the maximum belt
  acceleration (the contract) and report CMD_TIMEOUT until the next accepted command.
- DRIVE clamps each belt to the maximum belt speed keeping the ratio between them; the drives'
  setpoint rate limiter is set to the maximum belt acceleration (DRIVE, timeout) or to the braking
  deceleration (BRAKE, ESTOP, FAULT). COAST: motor force 0. BRAKE: active stop (hold zero speed).
- States: BOOT for `boot_time`, READY (braked, or commanded COAST/BRAKE), DRIVE, CMD_TIMEOUT,
  ESTOP (e-stop: brake), FAULT (a motor fault: that drive unpowered, the other brakes).
- A sensor reading that is NaN, infinite or out of its signal's range sets its fault bit and is not sent.
- CrawlerStatus every 100 ms and whenever state or fault bits change; sensor frames at the DBC rates.
Frames that are not MotorCommands are ignored by the core; undecodable ones are counted by reason in
`Firmware.bus_errors` (a simulator diagnostic). Nothing here raises on bus traffic.
"""

from __future__ import annotations

import ctypes
import math
from collections import Counter
from dataclasses import dataclass
from typing import ClassVar, NamedTuple, Protocol

import can

from firmware_protocol.codec import (
    COMMAND_TIMEOUT_S,
    MESSAGE_IDS,
    RATES_HZ,
    Frame,
    FrameError,
    ProtocolError,
    decode,
    decode_frame,
    encode_raw,
    raw_signals,
)
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    CrawlerFault,
    CrawlerState,
    CrawlerStatus,
    ImuAccel,
    ImuGyro,
    Message,
    Mode,
    MotorCommand,
    OdomPose,
    OdomVelocity,
    TrackPositions,
    TrackSpeeds,
)
from sim.errors import SimConfigError
from vtrack.errors import require_positive
from vtrack.vehicle import VehicleParams

MOTOR_COMMAND_ID = MESSAGE_IDS[MotorCommand]
_ESTOP_BIT = int(CrawlerFault.ESTOP_BUTTON)
_DRIVE_FAULTS = int(CrawlerFault.MOTOR_LEFT | CrawlerFault.MOTOR_RIGHT | CrawlerFault.OVERCURRENT)
_MOTOR_LEFT_BIT = int(CrawlerFault.MOTOR_LEFT)
_MOTOR_RIGHT_BIT = int(CrawlerFault.MOTOR_RIGHT)
_RX_STATUS = {"bad_length": 1, "crc": 2, "range": 3}  # crawler_e2e_rx_status; 4: repeated counter
_RX_REPEATED = 4
_MAX_TICK_GAP_US = 1_000_000
_SENT = (TrackSpeeds, TrackPositions, ImuGyro, ImuAccel, OdomVelocity, OdomPose, CrawlerStatus)  # ID order


@dataclass(frozen=True, slots=True)
class FirmwareParams:
    """Timing of the firmware and its battery (a 3S 2.2 Ah LiPo pack, sim/battery.py)."""

    command_timeout: float = COMMAND_TIMEOUT_S  # s without an accepted MotorCommand before braking
    brake_decel: float = 5.0  # m/s^2, setpoint ramp when braking (BRAKE, ESTOP, fault)
    boot_time: float = 0.05  # s in BOOT after power-on
    battery_full: float = 12.6  # V open-circuit, full
    battery_empty: float = 11.1  # V open-circuit, empty (the firmware's UNDERVOLTAGE threshold)
    battery_capacity: float = 2.2  # Ah
    battery_resistance: float = 0.08  # ohm, internal resistance (voltage sag under load)
    idle_current: float = 0.3  # A, electronics
    drive_efficiency: float = 0.6  # mechanical power / electrical power of the drives

    def __post_init__(self) -> None:
        require_positive("firmware parameter", {name: getattr(self, name) for name in (
            "command_timeout", "brake_decel", "battery_full", "battery_empty", "battery_capacity",
            "drive_efficiency")}, SimConfigError)
        for name in ("boot_time", "battery_resistance", "idle_current"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SimConfigError(f"firmware parameter {name} must be finite and >= 0, got {value!r}")
        if self.battery_empty >= self.battery_full or self.drive_efficiency > 1.0:
            raise SimConfigError("firmware: battery_empty must be below battery_full and drive_efficiency "
                                 "at most 1")
        if self.command_timeout > 4000.0 or self.boot_time > 4000.0:
            raise SimConfigError("firmware: command_timeout and boot_time must be at most 4000 s (32-bit us)")


class CoreConfig(NamedTuple):
    """fw_config_t and fw_config_ext_t of crawler_fw.h, in SI units and microseconds."""

    max_belt_speed: float
    max_belt_accel: float
    cmd_timeout_us: int
    brake_decel: float
    boot_us: int
    undervoltage_v: float

    @classmethod
    def of(cls, vehicle: VehicleParams, params: FirmwareParams) -> CoreConfig:
        return cls(vehicle.max_belt_speed, vehicle.max_belt_accel, round(params.command_timeout * 1e6),
                   params.brake_decel, round(params.boot_time * 1e6), params.battery_empty)


class SensorInputs(ctypes.Structure):
    """fw_sensors_t of crawler_fw.h: the readings the HAL hands the core every tick (both cores read this
    struct, so the Python reference sees the same float32 values as the C)."""

    _fields_ = [
        ("belt_left_mps", ctypes.c_float), ("belt_right_mps", ctypes.c_float),
        ("ticks_left", ctypes.c_int32), ("ticks_right", ctypes.c_int32),
        ("gyro_radps", ctypes.c_float * 3), ("accel_mps2", ctypes.c_float * 3),
        ("ground_vx_mps", ctypes.c_float), ("ground_vy_mps", ctypes.c_float),
        ("ground_quality", ctypes.c_uint8), ("pose_valid", ctypes.c_uint8),
        ("pose_x_m", ctypes.c_float), ("pose_y_m", ctypes.c_float), ("pose_theta_rad", ctypes.c_float),
        ("battery_v", ctypes.c_float), ("faults", ctypes.c_uint8), ("estop", ctypes.c_uint8),
    ]


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """What the firmware asks of the two drives (fw_drive_t; see sim.physics.Physics.set_drives)."""

    left: float
    right: float
    rate: float
    left_on: bool
    right_on: bool


class LastCommand(NamedTuple):
    """fw_command_t: the last accepted MotorCommand, clamped (0, 0, BRAKE before the first)."""

    left: float
    right: float
    mode: Mode
    accepted_any: bool


class FirmwareCore(Protocol):
    """The API of crawler_fw.h as both cores offer it (times in microseconds)."""

    def on_frame(self, can_id: int, data: bytes, now_us: int) -> int: ...
    def tick(self, now_us: int, sensors: SensorInputs) -> tuple[float, float, int, int]: ...
    def frames_due(self, now_us: int, sensors: SensorInputs) -> list[tuple[int, bytes]]: ...
    def rejected_commands(self) -> int: ...
    def faults(self) -> int: ...
    def drive_target(self) -> DriveCommand: ...
    def last_command(self) -> LastCommand: ...
    def next_deadline_us(self) -> int | None: ...


# --- the Python reference core ------------------------------------------------------------------------------

def f32(x: float) -> float:
    """x rounded to float32 (as C's float holds it)."""
    return ctypes.c_float(x).value


def _roundf(x: float) -> float:
    """C's roundf on a finite float: half away from zero."""
    return math.copysign(math.floor(abs(x) + 0.5), x)


def _to_raw(value: float, per_unit: float, lo: int, hi: int) -> int | None:
    """crawler_fw.c's to_raw(): round(value * per_unit) in float32, None when not finite or outside [lo, hi].
    The product of two float32 values is exact in double, so rounding it once to float32 is the C's."""
    r = f32(value * per_unit)
    if not math.isfinite(r):
        return None
    r = _roundf(r)
    return int(r) if lo <= r <= hi else None


def _scaler(message_type: type[Message]) -> tuple[tuple[float, int, int], ...]:
    """(raw units per physical unit, raw lo, raw hi) per field, from the DBC."""
    return tuple((float(round(1.0 / s.scale)), s.lo, s.hi) for s in raw_signals(message_type))


class ReferenceCore:
    """crawler_fw.c in Python, statement for statement (the reference the C is tested against)."""

    _SCALES: ClassVar = {m: _scaler(m) for m in (TrackSpeeds, ImuGyro, ImuAccel, OdomVelocity, OdomPose,
                                                 CrawlerStatus)}
    _COMMAND_SCALE = raw_signals(MotorCommand)[0].scale
    _PER_COMMAND = f32(_COMMAND_SCALE)  # crawler_fw.c's PER_MPS_COMMAND
    _PERIODS_US = tuple(round(1e6 / RATES_HZ[m]) for m in _SENT)

    def __init__(self, config: CoreConfig, now_us: int = 0) -> None:
        self._vmax = f32(max(config.max_belt_speed, 0.0))
        self._accel = f32(max(config.max_belt_accel, 0.0))
        self._timeout_us = config.cmd_timeout_us
        self._brake = f32(max(config.brake_decel, 0.0))
        self._boot_us = config.boot_us
        self._undervoltage = f32(config.undervoltage_v)
        self._init_us = now_us
        self._last_tick_us = now_us
        self._last_accept_us = 0
        self._rejected = 0
        self._last_counter = 0
        self._cmd = LastCommand(0.0, 0.0, Mode.BRAKE, False)
        self._drive = DriveCommand(0.0, 0.0, self._brake, True, True)
        self._ramp = [0.0, 0.0]
        self._state = CrawlerState.BOOT
        self._faults = 0
        self._sent: tuple[int, int] | None = None  # (state, faults) of the last CrawlerStatus sent
        self._counter = [0] * len(_SENT)
        self._next_due = [now_us + p for p in self._PERIODS_US]
        self._next_due[-1] = now_us

    # --- receiving ----------------------------------------------------------------------------------------

    def on_frame(self, can_id: int, data: bytes, now_us: int) -> int:
        if can_id != MOTOR_COMMAND_ID:
            return 0
        try:
            decoded = decode(can_id, data)
        except FrameError as exc:
            self._rejected = (self._rejected + 1) & 0xFFFF
            return -_RX_STATUS[exc.reason]
        if self._cmd.accepted_any and decoded.counter == self._last_counter:
            self._rejected = (self._rejected + 1) & 0xFFFF
            return -_RX_REPEATED
        msg = decoded.message
        assert isinstance(msg, MotorCommand)
        left = f32(round(msg.left_speed / self._COMMAND_SCALE) * self._PER_COMMAND)  # raw x scale, in float32
        right = f32(round(msg.right_speed / self._COMMAND_SCALE) * self._PER_COMMAND)
        left, right = self._clamp_keeping_ratio(left, right)
        self._last_counter = decoded.counter
        self._cmd = LastCommand(left, right, msg.mode, True)
        self._last_accept_us = now_us
        return 0

    def _clamp_keeping_ratio(self, left: float, right: float) -> tuple[float, float]:
        vmax = self._vmax
        a, b = abs(left), abs(right)
        if a >= b:
            if a > vmax:
                return math.copysign(vmax, left), min(max(f32(right * f32(vmax / a)), -vmax), vmax)
        elif b > vmax:
            return min(max(f32(left * f32(vmax / b)), -vmax), vmax), math.copysign(vmax, right)
        return left, right

    # --- time ---------------------------------------------------------------------------------------------

    def _sensor_faults(self, s: SensorInputs) -> int:
        faults = 0
        if self._track_speeds(s) is None or self._odom_velocity(s) is None:
            faults |= CrawlerFault.ODOMETRY
        if self._gyro(s) is None or self._accel_raws(s) is None:
            faults |= CrawlerFault.IMU
        if s.pose_valid and self._pose(s) is None:
            faults |= CrawlerFault.LOCALISER
        if self._battery(s) is None or s.battery_v < self._undervoltage:
            faults |= CrawlerFault.UNDERVOLTAGE
        return int(faults)

    def _next_state(self, now_us: int, hal_faults: int, estop: bool) -> CrawlerState:
        if estop:
            return CrawlerState.ESTOP
        if hal_faults & _DRIVE_FAULTS:
            return CrawlerState.FAULT
        if now_us < self._init_us or now_us - self._init_us < self._boot_us:
            return CrawlerState.BOOT
        if not self._cmd.accepted_any:
            return CrawlerState.READY
        if max(0, now_us - self._last_accept_us) >= self._timeout_us:
            return CrawlerState.CMD_TIMEOUT
        return CrawlerState.DRIVE if self._cmd.mode == Mode.DRIVE else CrawlerState.READY

    def _drive_for(self) -> DriveCommand:
        state = self._state
        if state == CrawlerState.DRIVE:
            return DriveCommand(self._cmd.left, self._cmd.right, self._accel, True, True)
        if state == CrawlerState.FAULT:
            return DriveCommand(0.0, 0.0, self._brake, not self._faults & _MOTOR_LEFT_BIT,
                                not self._faults & _MOTOR_RIGHT_BIT)
        if state == CrawlerState.READY and self._cmd.accepted_any and self._cmd.mode == Mode.COAST:
            return DriveCommand(0.0, 0.0, self._brake, False, False)
        if state == CrawlerState.CMD_TIMEOUT:  # the contract: ramp down at the acceleration limit
            return DriveCommand(0.0, 0.0, self._accel, True, True)
        return DriveCommand(0.0, 0.0, self._brake, True, True)

    def tick(self, now_us: int, sensors: SensorInputs) -> tuple[float, float, int, int]:
        estop = bool(sensors.estop) or bool(sensors.faults & _ESTOP_BIT)
        self._faults = sensors.faults | self._sensor_faults(sensors) | (_ESTOP_BIT if estop else 0)
        self._state = self._next_state(now_us, sensors.faults, estop)
        drive = self._drive = self._drive_for()
        gap_us = min(max(0, now_us - self._last_tick_us), _MAX_TICK_GAP_US)
        step = f32(drive.rate * f32(f32(gap_us) * f32(1e-6)))
        vmax = self._vmax
        outputs = []
        for i, (on, target, belt) in enumerate(((drive.left_on, drive.left, sensors.belt_left_mps),
                                                (drive.right_on, drive.right, sensors.belt_right_mps))):
            if on:
                ramp = self._ramp[i]
                if target > f32(ramp + step):
                    ramp = f32(ramp + step)
                elif target < f32(ramp - step):
                    ramp = f32(ramp - step)
                else:
                    ramp = target
                self._ramp[i] = ramp
                outputs.append(ramp)
            else:
                self._ramp[i] = belt if -vmax <= belt <= vmax else 0.0
                outputs.append(0.0)
        self._last_tick_us = now_us
        if self._state == CrawlerState.DRIVE:
            mode = Mode.DRIVE
        elif not drive.left_on and not drive.right_on:
            mode = Mode.COAST
        else:
            mode = Mode.BRAKE
        return outputs[0], outputs[1], int(mode), int(self._state)

    # --- sending ------------------------------------------------------------------------------------------

    def _raws(self, message_type: type[Message], values: tuple[float, ...]) -> list[int] | None:
        raws = []
        for value, (per_unit, lo, hi) in zip(values, self._SCALES[message_type], strict=False):
            raw = _to_raw(value, per_unit, lo, hi)
            if raw is None:
                return None
            raws.append(raw)
        return raws

    def _track_speeds(self, s: SensorInputs) -> list[int] | None:
        return self._raws(TrackSpeeds, (s.belt_left_mps, s.belt_right_mps))

    def _gyro(self, s: SensorInputs) -> list[int] | None:
        return self._raws(ImuGyro, tuple(s.gyro_radps))

    def _accel_raws(self, s: SensorInputs) -> list[int] | None:
        return self._raws(ImuAccel, tuple(s.accel_mps2))

    def _odom_velocity(self, s: SensorInputs) -> list[int] | None:
        raws = self._raws(OdomVelocity, (s.ground_vx_mps, s.ground_vy_mps))
        return None if raws is None or s.ground_quality > self._SCALES[OdomVelocity][2][2] else \
            [*raws, s.ground_quality]

    def _pose(self, s: SensorInputs) -> list[int] | None:
        return self._raws(OdomPose, (s.pose_x_m, s.pose_y_m, s.pose_theta_rad))

    def _battery(self, s: SensorInputs) -> int | None:
        per_unit, lo, hi = self._SCALES[CrawlerStatus][2]
        return _to_raw(s.battery_v, per_unit, lo, hi)

    def _build(self, i: int, s: SensorInputs) -> tuple[int, bytes] | None:
        message_type = _SENT[i]
        raws: list[int] | None
        if message_type is TrackSpeeds:
            raws = self._track_speeds(s)
        elif message_type is TrackPositions:
            raws = [s.ticks_left, s.ticks_right]
        elif message_type is ImuGyro:
            raws = self._gyro(s)
        elif message_type is ImuAccel:
            raws = self._accel_raws(s)
        elif message_type is OdomVelocity:
            raws = self._odom_velocity(s)
        elif message_type is OdomPose:
            raws = self._pose(s) if s.pose_valid else None
        else:
            battery = self._battery(s)
            raws = [int(self._state), self._faults, 0 if battery is None else battery, self._rejected,
                    PROTOCOL_VERSION]
        if raws is None:
            return None
        frame = encode_raw(message_type, raws, self._counter[i])
        self._counter[i] = (self._counter[i] + 1) % 16
        return frame

    def frames_due(self, now_us: int, sensors: SensorInputs) -> list[tuple[int, bytes]]:
        out = []
        status = len(_SENT) - 1
        for i, period in enumerate(self._PERIODS_US):
            periodic = now_us >= self._next_due[i]
            changed = i == status and self._sent != (self._state, self._faults)
            if not (periodic or changed):
                continue
            if periodic:
                due = self._next_due[i] + period
                if due <= now_us:
                    due += ((now_us - due) // period + 1) * period
                self._next_due[i] = due
            frame = self._build(i, sensors)
            if frame is not None:
                out.append(frame)
                if i == status:
                    self._sent = (self._state, self._faults)
        return out

    # --- queries ------------------------------------------------------------------------------------------

    def rejected_commands(self) -> int:
        return self._rejected

    def faults(self) -> int:
        return self._faults

    def drive_target(self) -> DriveCommand:
        return self._drive

    def last_command(self) -> LastCommand:
        return self._cmd

    def next_deadline_us(self) -> int | None:
        if self._state == CrawlerState.BOOT:
            return self._init_us + self._boot_us
        if self._cmd.accepted_any and self._state in (CrawlerState.DRIVE, CrawlerState.READY):
            return self._last_accept_us + self._timeout_us
        return None


# --- the simulator's interface ------------------------------------------------------------------------------

def _us(t: float) -> int:
    return round(t * 1_000_000)


class Firmware:
    """The firmware on the simulated bus, whichever core runs it; time is simulation seconds."""

    def __init__(self, core: FirmwareCore, name: str) -> None:
        self.core = core
        self.name = name  # "c" or "python"
        self.rejected = 0  # total refused MotorCommand frames (the frame carries it modulo 2^16)
        self.bus_errors: Counter[str] = Counter()  # other undecodable frames, by FrameError.reason
        self.state = CrawlerState.BOOT
        self.faults = 0  # CrawlerFault bits

    @property
    def setpoints(self) -> tuple[float, float]:
        """The last accepted command's belt speeds, clamped."""
        cmd = self.core.last_command()
        return cmd.left, cmd.right

    def receive(self, t: float, frame: can.Message) -> None:
        """Handle one frame from the bus at time t; never raises."""
        if frame.arbitration_id != MOTOR_COMMAND_ID or frame.is_extended_id:
            try:
                decode_frame(frame)
            except FrameError as exc:
                self.bus_errors[exc.reason] += 1
            except ProtocolError:
                self.bus_errors["malformed"] += 1
            return
        data = b"" if frame.is_remote_frame or frame.is_error_frame else bytes(frame.data)
        if self.core.on_frame(MOTOR_COMMAND_ID, data, _us(t)) < 0:
            self.rejected += 1

    def update(self, t: float, sensors: SensorInputs) -> bool:
        """fw_tick at time t; True if the state or the fault bits changed."""
        state = CrawlerState(self.core.tick(_us(t), sensors)[3])
        faults = self.core.faults()
        changed = state is not self.state or faults != self.faults
        self.state, self.faults = state, faults
        return changed

    def frames_due(self, t: float, sensors: SensorInputs) -> list[can.Message]:
        """fw_frames_due at time t, as classic data frames stamped t."""
        return [Frame(arbitration_id=can_id, data=data, is_extended_id=False, timestamp=t)
                for can_id, data in self.core.frames_due(_us(t), sensors)]

    def next_deadline(self) -> float | None:
        """The next time at which the state changes by itself (end of boot, command timeout)."""
        deadline = self.core.next_deadline_us()
        return None if deadline is None else deadline / 1e6

    def drive_command(self) -> DriveCommand:
        """Targets for the drives in the current state."""
        return self.core.drive_target()
