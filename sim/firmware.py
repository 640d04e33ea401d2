"""The crawler firmware's obligations under the CAN contract (docs/protocol.md), as the simulator runs them.

- A MotorCommand is accepted only with a valid CRC and a counter different from the last accepted
  one; every refused MotorCommand frame (bad CRC, length or value, repeated counter, remote or
  extended frame on its ID) is counted in RejectedCommands (16 bits on the bus, wrapping).
- No accepted MotorCommand for `command_timeout` (200 ms): brake to standstill and report CMD_TIMEOUT
  until the next accepted command.
- Setpoints are clamped to the vehicle's maximum belt speed; the drives' setpoint rate limiter is set
  to the maximum belt acceleration (DRIVE) or to the braking deceleration (BRAKE, timeout, ESTOP).
- Mode COAST: motor force 0. DRIVE: follow the setpoints. BRAKE: active stop (hold zero speed).
- States: BOOT for `boot_time`, READY (braked, or commanded COAST/BRAKE), DRIVE, CMD_TIMEOUT,
  ESTOP (e-stop fault injected: brake), FAULT (a motor fault: that drive unpowered, the other brakes).
- CrawlerStatus every 100 ms and whenever state or fault bits change; the battery is a 3S LiPo model.
Frames that are not MotorCommands are ignored; undecodable ones are counted by reason in `bus_errors`.
Nothing here raises on bus traffic.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import can

from firmware_protocol.codec import MESSAGE_IDS, FrameError, ProtocolError, decode_frame
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    CrawlerFault,
    CrawlerState,
    CrawlerStatus,
    Mode,
    MotorCommand,
)
from sim.errors import SimConfigError
from vtrack.errors import require_positive
from vtrack.vehicle import VehicleParams

MOTOR_COMMAND_ID = MESSAGE_IDS[MotorCommand]
_ESTOP_BIT = int(CrawlerFault.ESTOP_BUTTON)
_UNDERVOLTAGE_BIT = int(CrawlerFault.UNDERVOLTAGE)
_MOTOR_LEFT_BIT = int(CrawlerFault.MOTOR_LEFT)
_MOTOR_RIGHT_BIT = int(CrawlerFault.MOTOR_RIGHT)


@dataclass(frozen=True, slots=True)
class FirmwareParams:
    """Timing of the firmware and its battery (a 3S 2.2 Ah LiPo pack)."""

    command_timeout: float = 0.2  # s without an accepted MotorCommand before braking (the contract)
    brake_decel: float = 5.0  # m/s^2, setpoint ramp when braking (timeout, BRAKE, ESTOP, fault)
    boot_time: float = 0.05  # s in BOOT after power-on
    battery_full: float = 12.6  # V open-circuit, full
    battery_empty: float = 11.1  # V open-circuit, empty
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


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """What the firmware asks of the two drives (see sim.physics.Physics.set_drives)."""

    left: float
    right: float
    rate: float
    left_on: bool
    right_on: bool


class Firmware:
    """State machine and command checks; time is passed in (simulation seconds)."""

    def __init__(self, vehicle: VehicleParams, params: FirmwareParams) -> None:
        self.vehicle = vehicle
        self.params = params
        self.state = CrawlerState.BOOT
        self.faults = 0  # CrawlerFault bits
        self.rejected = 0  # total refused MotorCommand frames (the frame carries it modulo 2^16)
        self.bus_errors: Counter[str] = Counter()  # other undecodable frames, by FrameError.reason
        self.mode = Mode.BRAKE
        self.setpoints = (0.0, 0.0)
        self._last_counter: int | None = None
        self._last_accept: float | None = None
        self._charge_used = 0.0  # Ah
        self._current = params.idle_current

    # --- bus ------------------------------------------------------------------------------------------------

    def receive(self, t: float, frame: can.Message) -> None:
        """Handle one frame from the bus at time t; never raises."""
        is_command = frame.arbitration_id == MOTOR_COMMAND_ID and not frame.is_extended_id
        try:
            decoded = decode_frame(frame)
        except FrameError as exc:
            if is_command:
                self.rejected += 1
            else:
                self.bus_errors[exc.reason] += 1
            return
        except ProtocolError:
            self.bus_errors["malformed"] += 1
            return
        msg = decoded.message
        if not isinstance(msg, MotorCommand):
            return  # BridgeHeartbeat and other nodes' traffic: nothing to do
        if decoded.counter == self._last_counter:
            self.rejected += 1
            return
        self._last_counter = decoded.counter
        self._last_accept = t
        limit = self.vehicle.max_belt_speed
        self.mode = msg.mode
        self.setpoints = (min(max(msg.left_speed, -limit), limit), min(max(msg.right_speed, -limit), limit))

    # --- time -----------------------------------------------------------------------------------------------

    def update(self, t: float, *, estop: bool, motor_faults: int) -> bool:
        """Recompute the state at time t from commands, timeout and injected faults (`motor_faults`:
        CrawlerFault motor bits); True if the state or the fault bits changed."""
        faults = motor_faults | (_ESTOP_BIT if estop else 0)
        if self._open_circuit() - self.params.battery_resistance * self._current < self.params.battery_empty:
            faults |= _UNDERVOLTAGE_BIT
        if estop:
            state = CrawlerState.ESTOP
        elif motor_faults:
            state = CrawlerState.FAULT
        elif t < self.params.boot_time:
            state = CrawlerState.BOOT
        elif self._last_accept is None:
            state = CrawlerState.READY
        elif t - self._last_accept >= self.params.command_timeout - 1e-9:
            state = CrawlerState.CMD_TIMEOUT
        else:
            state = CrawlerState.DRIVE if self.mode == Mode.DRIVE else CrawlerState.READY
        changed = state is not self.state or faults != self.faults
        self.state, self.faults = state, faults
        return changed

    def next_deadline(self) -> float | None:
        """The next time at which the state changes by itself (end of boot, command timeout)."""
        if self.state == CrawlerState.BOOT:
            return self.params.boot_time
        if self._last_accept is not None and self.state in (CrawlerState.DRIVE, CrawlerState.READY):
            return self._last_accept + self.params.command_timeout
        return None

    def drive_command(self) -> DriveCommand:
        """Targets for the drives in the current state."""
        brake = self.params.brake_decel
        if self.state == CrawlerState.DRIVE:
            return DriveCommand(*self.setpoints, self.vehicle.max_belt_accel, True, True)
        if self.state == CrawlerState.FAULT:
            return DriveCommand(0.0, 0.0, brake, not self.faults & _MOTOR_LEFT_BIT,
                                not self.faults & _MOTOR_RIGHT_BIT)
        if self.state == CrawlerState.READY and self._last_accept is not None and self.mode == Mode.COAST:
            return DriveCommand(0.0, 0.0, brake, False, False)
        return DriveCommand(0.0, 0.0, brake, True, True)

    # --- battery and status ---------------------------------------------------------------------------------

    def draw(self, dt: float, mechanical_power: float) -> None:
        """Discharge the battery over dt at the drives' mechanical power (W, absolute)."""
        ocv = self._open_circuit()
        self._current = self.params.idle_current + mechanical_power / (self.params.drive_efficiency * ocv)
        self._charge_used += self._current * dt / 3600.0

    def _open_circuit(self) -> float:
        p = self.params
        soc = max(0.0, 1.0 - self._charge_used / p.battery_capacity)
        return p.battery_empty + soc * (p.battery_full - p.battery_empty)

    def battery_voltage(self) -> float:
        """Terminal voltage: open-circuit voltage (linear in charge) minus the internal resistance drop."""
        return max(0.0, self._open_circuit() - self.params.battery_resistance * self._current)

    def status(self) -> CrawlerStatus:
        return CrawlerStatus(self.state, self.faults, round(self.battery_voltage(), 3),
                             self.rejected % 65536, PROTOCOL_VERSION)
