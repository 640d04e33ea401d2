"""The crawler CAN contract's messages as plain typed values (SI units, REP-103 axes).

One frozen dataclass per DBC message; the class name is the DBC message name and each field is the
snake_case form of a DBC signal name (``left_speed`` <-> ``LeftSpeed``). Counter and CRC are framing,
handled by :mod:`firmware_protocol.codec`, so they are not fields. Values are checked when encoded,
not when constructed, to keep construction cheap on the simulator's hot path.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import get_args

PROTOCOL_VERSION = 1
"""Version of the contract this package implements (the DBC's VERSION and the ProtocolVersion signals)."""


class Mode(IntEnum):
    """MotorCommand.Mode: what the crawler's drives do with the setpoints."""

    COAST = 0  # motors off
    DRIVE = 1  # follow the belt speed setpoints
    BRAKE = 2  # active stop


class BridgeState(IntEnum):
    """BridgeHeartbeat.State: the vehicle service's tracking state machine."""

    IDLE = 0
    TRACKING = 1
    FINISHED = 2
    STOPPED = 3
    FAULT = 4


class CrawlerState(IntEnum):
    """CrawlerStatus.State: the crawler firmware's state."""

    BOOT = 0
    READY = 1
    DRIVE = 2
    CMD_TIMEOUT = 3  # no accepted MotorCommand for 200 ms: braking to standstill
    ESTOP = 4
    FAULT = 5


class CrawlerFault(IntFlag):
    """Bits of CrawlerStatus.Faults (bit 0 first), so a receiver can name every fault it is told."""

    MOTOR_LEFT = 1 << 0
    MOTOR_RIGHT = 1 << 1
    OVERCURRENT = 1 << 2
    UNDERVOLTAGE = 1 << 3
    IMU = 1 << 4
    ODOMETRY = 1 << 5
    LOCALISER = 1 << 6
    ESTOP_BUTTON = 1 << 7


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Belt speed setpoints (m/s, + forward), vehicle computer -> crawler every control cycle."""

    left_speed: float
    right_speed: float
    mode: Mode


@dataclass(frozen=True, slots=True)
class BridgeHeartbeat:
    """Vehicle service liveness and state, vehicle computer -> crawler at 10 Hz."""

    state: BridgeState
    protocol_version: int


@dataclass(frozen=True, slots=True)
class TrackSpeeds:
    """Measured belt speeds (m/s, + forward)."""

    left_speed: float
    right_speed: float


@dataclass(frozen=True, slots=True)
class TrackPositions:
    """Belt encoder counts, signed 32-bit and wrapping (encoding reduces any int modulo 2^32)."""

    left_ticks: int
    right_ticks: int


@dataclass(frozen=True, slots=True)
class ImuGyro:
    """Body-frame angular rate (rad/s); rate_z is the yaw rate, counter-clockwise positive."""

    rate_x: float
    rate_y: float
    rate_z: float


@dataclass(frozen=True, slots=True)
class ImuAccel:
    """Body-frame specific force (m/s^2); about +9.81 on z at rest on level ground."""

    accel_x: float
    accel_y: float
    accel_z: float


@dataclass(frozen=True, slots=True)
class OdomVelocity:
    """Body-frame velocity of the vehicle centre over ground (m/s) and its quality (0-100 %)."""

    vx: float
    vy: float
    quality: float


@dataclass(frozen=True, slots=True)
class OdomPose:
    """World pose of the vehicle centre from an external localiser (m, m, rad in [-pi, pi])."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True, slots=True)
class CrawlerStatus:
    """Firmware status: state, fault bits (see CrawlerFault), battery (V), refused commands (wrapping)."""

    state: CrawlerState
    faults: int
    battery_voltage: float
    rejected_commands: int
    protocol_version: int


Message = (
    MotorCommand
    | BridgeHeartbeat
    | TrackSpeeds
    | TrackPositions
    | ImuGyro
    | ImuAccel
    | OdomVelocity
    | OdomPose
    | CrawlerStatus
)
"""Any message of the contract."""

MESSAGE_TYPES: tuple[type[Message], ...] = get_args(Message)
"""Every message class, in CAN ID order."""
