"""Fault injection: each fault does what the reliability tests rely on, and only in its window."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from firmware_protocol.codec import MESSAGE_IDS, FrameError, decode_frame
from firmware_protocol.messages import ImuAccel, ImuGyro, OdomPose, TrackSpeeds
from sim.errors import SimConfigError
from sim.faults import Corrupt, Delay, EStop, MotorFault, RandomFrames, Silence, parse_fault
from sim.sensors import SensorNoise
from tests.test_sim_support import Driver, make_sim


def frames_of(faults: list, duration: float = 4.0, seed: int = 1) -> list:
    driver = Driver(make_sim(noise=SensorNoise(), seed=seed, faults=faults))
    driver.drive(0.2, 0.3, duration, keep=True)
    return driver.frames


def test_parse_fault_reads_the_cli_forms() -> None:
    assert parse_fault("silence:gyro,pose:2:3") == Silence(("gyro", "pose"), 2.0, 3.0)
    assert parse_fault("silence:ImuAccel:2") == Silence(("ImuAccel",), 2.0, math.inf)
    assert parse_fault("corrupt:0.1") == Corrupt(0.1)
    assert parse_fault("random:50:1:2") == RandomFrames(50.0, 1.0, 2.0)
    assert parse_fault("delay:pose:0.05:1:4") == Delay(0.05, 1.0, 4.0, sensors=("pose",))
    assert parse_fault("estop:5") == EStop(5.0)
    assert parse_fault("motor:left:3:6") == MotorFault("left", 3.0, 6.0)


@pytest.mark.parametrize(("spec", "says"), [
    ("flood:3", "valid: silence, corrupt"),
    ("silence:gyro", "expected silence:SENSOR"),
    ("silence:compass:1", "unknown sensor 'compass'"),
    ("corrupt:1.5", "fraction must be in (0, 1]"),
    ("corrupt:x", "expected corrupt:FRACTION"),
    ("estop:3:2", "start < end"),
    ("motor:middle:1", "'left' or 'right'"),
    ("delay:pose:-1", "delay: must be in (0, 10]"),
])
def test_bad_fault_specs_are_refused_with_the_reason(spec: str, says: str) -> None:
    with pytest.raises(SimConfigError) as info:
        parse_fault(spec)
    assert says in str(info.value)


def test_silence_drops_that_sensor_only_within_the_window() -> None:
    frames = frames_of([Silence(("gyro",), 1.0, 2.0)])
    gyro = [f.timestamp for f in frames if f.arbitration_id == MESSAGE_IDS[ImuGyro]]
    accel = [f.timestamp for f in frames if f.arbitration_id == MESSAGE_IDS[ImuAccel]]
    assert not [t for t in gyro if 1.0 <= t < 2.0]
    assert len([t for t in gyro if t < 1.0]) == 199 and len([t for t in gyro if t >= 2.0]) == 401
    assert len([t for t in accel if 1.0 <= t < 2.0]) == 200


def test_corrupt_flips_bits_in_about_that_fraction_of_frames() -> None:
    clean = frames_of([])
    dirty = frames_of([Corrupt(0.2)])
    assert [f.timestamp for f in clean] == [f.timestamp for f in dirty]
    changed = sum(bytes(a.data) != bytes(b.data) for a, b in zip(clean, dirty, strict=True))
    assert changed / len(clean) == pytest.approx(0.2, abs=0.03)
    reasons = Counter()
    for frame in dirty:
        try:
            decode_frame(frame)
        except FrameError as exc:
            reasons[exc.reason] += 1
    assert reasons["crc"] > 0  # the CRC'd messages catch their corruption at the receiver


def test_random_frames_arrive_at_about_their_rate_in_time_order() -> None:
    clean = frames_of([])
    noisy = frames_of([RandomFrames(200.0, 1.0, 3.0)])
    extra = len(noisy) - len(clean)
    assert extra == pytest.approx(400, rel=0.2)
    extras = [f for f in noisy if f.timestamp not in {c.timestamp for c in clean}]
    assert all(1.0 <= f.timestamp <= 3.0 for f in extras)
    stamps = [f.timestamp for f in noisy]
    assert stamps == sorted(stamps)


def test_delay_shifts_frames_late_and_keeps_time_order() -> None:
    clean = frames_of([])
    late = frames_of([Delay(0.05, 1.0, 2.0, sensors=("pose",))])
    pose_id = MESSAGE_IDS[OdomPose]
    clean_pose = [f.timestamp for f in clean if f.arbitration_id == pose_id]
    late_pose = [f.timestamp for f in late if f.arbitration_id == pose_id]
    assert len(late_pose) == len(clean_pose)
    for a, b in zip(clean_pose, late_pose, strict=True):
        assert b == pytest.approx(a + 0.05 if 1.0 <= a < 2.0 else a)
    stamps = [f.timestamp for f in late]
    assert stamps == sorted(stamps)
    speeds = [f.timestamp for f in late if f.arbitration_id == MESSAGE_IDS[TrackSpeeds]]
    assert speeds == [f.timestamp for f in clean if f.arbitration_id == MESSAGE_IDS[TrackSpeeds]]
