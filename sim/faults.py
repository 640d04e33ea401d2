"""Fault injection for the reliability tests: on the crawler's outgoing frames and in its firmware.

Frame faults (applied to every frame the simulator sends, by sensor and time window [start, end)):
- `Silence(sensors, start, end)`: the frames are not sent.
- `Corrupt(fraction, ...)`: that fraction of frames gets one random payload bit flipped (the CRC'd
  messages then fail their CRC at the receiver; the others carry a wrong value, as a faulty gateway
  would pass on).
- `RandomFrames(rate_hz, ...)`: extra frames with random 11-bit IDs (half of them the crawler's own
  contract IDs, never the vehicle computer's), random length and payload, at that mean rate.
- `Delay(delay, ...)`: the frames arrive `delay` seconds late (timestamp and order follow).
Firmware faults: `EStop(start, end)` (state ESTOP, braking, fault bit ESTOP_BUTTON) and
`MotorFault(side, start, end)` (state FAULT, that drive unpowered, the other braking).

`parse_fault` reads the CLI form, e.g. "silence:gyro:2:3", "corrupt:0.1", "random:50:0:10",
"delay:pose:0.05:1:4", "estop:5", "motor:left:3:6". Sensor names are message names (TrackSpeeds,
...) or the aliases in SENSOR_ALIASES; times are simulation seconds, end defaults to forever.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import can
import numpy as np

from firmware_protocol.codec import MESSAGE_IDS
from firmware_protocol.messages import MESSAGE_TYPES, CrawlerFault, CrawlerStatus
from sim.errors import SimConfigError
from sim.sensors import SENSOR_MESSAGES

_CRAWLER_MESSAGES = (*SENSOR_MESSAGES, CrawlerStatus)
_BY_NAME = {cls.__name__.lower(): (cls.__name__,) for cls in _CRAWLER_MESSAGES}
SENSOR_ALIASES: dict[str, tuple[str, ...]] = {
    "speeds": ("TrackSpeeds",),
    "ticks": ("TrackPositions",),
    "belts": ("TrackSpeeds", "TrackPositions"),
    "gyro": ("ImuGyro",),
    "accel": ("ImuAccel",),
    "imu": ("ImuGyro", "ImuAccel"),
    "ground_speed": ("OdomVelocity",),
    "pose": ("OdomPose",),
    "status": ("CrawlerStatus",),
    "all": tuple(cls.__name__ for cls in _CRAWLER_MESSAGES),
}
_ID_OF = {cls.__name__: MESSAGE_IDS[cls] for cls in _CRAWLER_MESSAGES}


def sensor_ids(names: Iterable[str]) -> frozenset[int]:
    """CAN IDs of the named sensors (message names or aliases, case-insensitive)."""
    ids = set()
    for name in names:
        key = name.strip().lower()
        messages = SENSOR_ALIASES.get(key) or _BY_NAME.get(key)
        if messages is None:
            valid = ", ".join([*(cls.__name__ for cls in _CRAWLER_MESSAGES), *SENSOR_ALIASES])
            raise SimConfigError(f"unknown sensor {name!r}; valid: {valid}")
        ids.update(_ID_OF[m] for m in messages)
    return frozenset(ids)


def _window(start: float, end: float, what: str) -> None:
    if not (math.isfinite(start) and start >= 0.0 and end > start):
        raise SimConfigError(f"{what}: needs 0 <= start < end, got start={start!r} end={end!r}")


@dataclass(frozen=True, slots=True)
class Silence:
    sensors: tuple[str, ...]
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self) -> None:
        _window(self.start, self.end, "silence")
        sensor_ids(self.sensors)


@dataclass(frozen=True, slots=True)
class Corrupt:
    fraction: float
    start: float = 0.0
    end: float = math.inf
    sensors: tuple[str, ...] = ("all",)

    def __post_init__(self) -> None:
        _window(self.start, self.end, "corrupt")
        if not 0.0 < self.fraction <= 1.0:
            raise SimConfigError(f"corrupt: fraction must be in (0, 1], got {self.fraction!r}")
        sensor_ids(self.sensors)


@dataclass(frozen=True, slots=True)
class RandomFrames:
    rate_hz: float
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self) -> None:
        _window(self.start, self.end, "random")
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 10000.0):
            raise SimConfigError(f"random: rate must be in (0, 10000] frames/s, got {self.rate_hz!r}")


@dataclass(frozen=True, slots=True)
class Delay:
    delay: float
    start: float = 0.0
    end: float = math.inf
    sensors: tuple[str, ...] = ("all",)

    def __post_init__(self) -> None:
        _window(self.start, self.end, "delay")
        if not (math.isfinite(self.delay) and 0.0 < self.delay <= 10.0):
            raise SimConfigError(f"delay: must be in (0, 10] s, got {self.delay!r}")
        sensor_ids(self.sensors)


@dataclass(frozen=True, slots=True)
class EStop:
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self) -> None:
        _window(self.start, self.end, "estop")


@dataclass(frozen=True, slots=True)
class MotorFault:
    side: str
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self) -> None:
        _window(self.start, self.end, "motor")
        if self.side not in ("left", "right"):
            raise SimConfigError(f"motor: side must be 'left' or 'right', got {self.side!r}")


Fault = Silence | Corrupt | RandomFrames | Delay | EStop | MotorFault
FAULT_TYPES = (Silence, Corrupt, RandomFrames, Delay, EStop, MotorFault)


def parse_fault(spec: str) -> Fault:
    """Parse the CLI form of a fault (see the module docstring)."""
    kind, *args = spec.strip().split(":")
    usage = {
        "silence": "silence:SENSOR[,SENSOR]:START[:END]",
        "corrupt": "corrupt:FRACTION[:START[:END]]",
        "random": "random:RATE_HZ[:START[:END]]",
        "delay": "delay:SENSOR[,SENSOR]:SECONDS[:START[:END]]",
        "estop": "estop:START[:END]",
        "motor": "motor:left|right:START[:END]",
    }
    if kind not in usage:
        raise SimConfigError(f"unknown fault {kind!r} in {spec!r}; valid: {', '.join(usage)}")
    try:
        if kind in ("silence", "motor"):
            if not 2 <= len(args) <= 3:
                raise ValueError
            times = [float(a) for a in args[1:]]
            if kind == "silence":
                return Silence(tuple(args[0].split(",")), *times)
            return MotorFault(args[0], *times)
        if kind == "delay":
            if not 2 <= len(args) <= 4:
                raise ValueError
            return Delay(float(args[1]), *(float(a) for a in args[2:]), sensors=tuple(args[0].split(",")))
        if kind == "estop":
            if not 1 <= len(args) <= 2:
                raise ValueError
            return EStop(*(float(a) for a in args))
        if not 1 <= len(args) <= 3:
            raise ValueError
        values = [float(a) for a in args]
        return Corrupt(*values) if kind == "corrupt" else RandomFrames(*values)
    except SimConfigError:
        raise
    except ValueError:
        raise SimConfigError(f"fault {spec!r}: expected {usage[kind]}") from None


class FaultInjector:
    """Applies the frame faults to outgoing frames; reports the firmware faults active at a time."""

    def __init__(self, faults: Iterable[Fault], rng: np.random.Generator) -> None:
        self._rng = rng
        self.faults: list[Fault] = []
        self._frame_faults: list[tuple[Silence | Corrupt | Delay, frozenset[int]]] = []
        self._firmware_faults: list[EStop | MotorFault] = []
        self._held: list[can.Message] = []  # delayed frames, not yet due
        self._random_until = 0.0
        self._ids = [MESSAGE_IDS[cls] for cls in _CRAWLER_MESSAGES]
        self._vehicle_computer_ids = {MESSAGE_IDS[cls] for cls in MESSAGE_TYPES} - set(self._ids)
        for fault in faults:
            self.add(fault)

    def add(self, fault: Fault) -> None:
        if not isinstance(fault, FAULT_TYPES):
            raise SimConfigError(f"not a fault specification: {fault!r}")
        self.faults.append(fault)
        if isinstance(fault, Silence | Corrupt | Delay):
            self._frame_faults.append((fault, sensor_ids(fault.sensors)))
        elif isinstance(fault, EStop | MotorFault):
            self._firmware_faults.append(fault)

    def edges(self) -> list[float]:
        """Start and end times of the firmware faults (the simulator steps exactly to them)."""
        return [t for f in self._firmware_faults for t in (f.start, f.end) if math.isfinite(t)]

    def firmware_faults(self, t: float) -> tuple[bool, int]:
        """(e-stop pressed, CrawlerFault motor bits) at time t."""
        estop = False
        bits = 0
        for f in self._firmware_faults:
            if f.start <= t < f.end:
                if isinstance(f, EStop):
                    estop = True
                else:
                    bits |= int(CrawlerFault.MOTOR_LEFT if f.side == "left" else CrawlerFault.MOTOR_RIGHT)
        return estop, bits

    def apply(self, frames: list[can.Message], t_from: float, t_to: float) -> list[can.Message]:
        """The frames as they reach the bus for the interval (t_from, t_to], in time order."""
        if not self.faults and not self._held:
            return frames
        out = []
        for frame in frames:
            ts = frame.timestamp
            dropped = False
            for f, ids in self._frame_faults:
                if not (f.start <= ts < f.end and frame.arbitration_id in ids):
                    continue
                if isinstance(f, Silence):
                    dropped = True
                elif isinstance(f, Delay):
                    frame.timestamp = ts + f.delay
                elif len(frame.data) and self._rng.random() < f.fraction:
                    bit = int(self._rng.integers(8 * len(frame.data)))
                    frame.data[bit // 8] ^= 1 << (bit % 8)
            if not dropped:
                out.append(frame)
        out.extend(self._random_frames(t_from, t_to))
        due = [m for m in self._held + out if m.timestamp <= t_to + 1e-9]
        self._held = [m for m in self._held + out if m.timestamp > t_to + 1e-9]
        due.sort(key=lambda m: m.timestamp)
        return due

    def _random_frames(self, t_from: float, t_to: float) -> list[can.Message]:
        frames = []
        for f in self.faults:
            if not isinstance(f, RandomFrames):
                continue
            lo, hi = max(t_from, f.start), min(t_to, f.end)
            if hi <= lo:
                continue
            for _ in range(int(self._rng.poisson(f.rate_hz * (hi - lo)))):
                rng = self._rng
                can_id = int(rng.choice(self._ids)) if rng.random() < 0.5 else int(rng.integers(0x800))
                if can_id in self._vehicle_computer_ids:  # the crawler does not impersonate the bridge
                    can_id = self._ids[0]
                data = rng.integers(256, size=int(rng.integers(9)), dtype=np.uint8).tobytes()
                frames.append(can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                                          timestamp=float(rng.uniform(lo, hi))))
        return frames
