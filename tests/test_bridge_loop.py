"""The control loop in lockstep with the real simulator over a python-can virtual bus: tracking, states,
safety (stale sensors, crawler faults), commands, frames out, telemetry, the recording."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import can
import numpy as np
import pytest
from rerun.chunk import RrdReader

from bridge.config import default_config
from bridge.loop import ControlLoop, parse_json_yielding
from bridge.recorder import Recorder
from firmware_protocol.codec import decode_frame
from firmware_protocol.messages import (
    BridgeHeartbeat,
    BridgeState,
    ImuGyro,
    Mode,
    MotorCommand,
    OdomPose,
    OdomVelocity,
    TrackSpeeds,
)
from harness.lockstep import Lockstep
from sim.faults import Corrupt, EStop, RandomFrames, Silence
from sim.simulator import SimConfig, Simulator
from station.recording import read_recording, summarise
from vtrack.paths import circle, figure_eight, line
from vtrack.payload import trajectory_to_payload

CONCRETE = SimConfig(ground="concrete", seed=3)
PERIOD = default_config().period_s


def ready(ls: Lockstep, timeout: float = 5.0) -> Lockstep:
    """Step until the estimator has converged (uploads are accepted from then on)."""
    while ls.loop.not_ready() is not None:
        ls.step()
        assert ls.t < timeout, "the estimator did not converge"
    return ls


def test_figure_eight_on_concrete_is_followed_to_finished(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path / "crawler1-20260101T000000Z.rrd", vehicle_id="crawler1",
                        strategy="predicted", batch_s=0.05)
    trajectory = figure_eight(2.0, 0.3)
    with Lockstep(CONCRETE, default_config(), "predicted", recorder=recorder) as ls:
        ready(ls)
        reply = ls.upload(trajectory_to_payload(trajectory))
        assert reply["accepted"] and reply["duration"] == pytest.approx(trajectory.duration)
        result = ls.run(ls.t + trajectory.duration + 10.0)
    recorder.close()
    print(f"\nfigure-eight on concrete, predicted: RMS {1e3 * result.rms_m:.1f} mm, "
          f"max {1e3 * result.max_m:.1f} mm, heading RMS {result.heading_rms_rad:.3f} rad, "
          f"{result.speed_factor:.0f}x real time")
    assert result.completed and result.final_state == "FINISHED" and not result.faults
    assert result.rms_m < 0.03
    assert [s for _, s in result.states] == ["IDLE", "TRACKING", "FINISHED"]
    # The recording holds the run: desired path, the accepted upload and the state change, the errors.
    entities = {chunk.entity_path for chunk in RrdReader(recorder.path).stream().to_chunks()}
    expected = {"/world/path/desired", "/world/path/estimate", "/error/position_cm", "/sphere/beta",
                "/events", "/desired/x", "/world/path/truth", "/truth/x", "/truth/velocity/omega",
                "/truth/ground", "/world/ground/0", "/world/ground/0/name", "/world/vehicle", "/state/name"}
    assert expected <= entities
    # The simulator's truth went into the recording: `vtrack review --summary` finds the run's true error.
    summary = summarise(read_recording(recorder.path))
    assert summary.true_error is not None and summary.estimate_error is not None
    assert summary.true_error.rms_m == pytest.approx(result.rms_m, rel=1e-9)
    assert summary.true_error.max_m == pytest.approx(result.max_m, rel=1e-9)
    assert summary.estimate_error.rms_m < 0.01


@pytest.mark.parametrize("strategy", ["naive", "pure-pursuit", "fixed", "ekf-icr", "oracle"])
def test_every_strategy_runs_in_lockstep(strategy: str) -> None:
    trajectory = circle(0.6, 0.25, laps=0.5)
    with Lockstep(CONCRETE, default_config(), strategy, transport="direct") as ls:
        ready(ls)
        assert ls.upload(trajectory_to_payload(trajectory))["accepted"]
        result = ls.run(ls.t + trajectory.duration + 10.0)
    assert result.completed, (strategy, result.final_state, result.faults)
    assert math.isfinite(result.rms_m)  # how well each one tracks is the benchmark's question


def test_direct_transport_gives_the_same_run_as_the_virtual_bus() -> None:
    trajectory = line(0.5, 0.3)
    results = []
    for transport in ("virtual", "direct"):
        with Lockstep(CONCRETE, default_config(), "predicted", transport=transport) as ls:
            ready(ls)
            ls.upload(trajectory_to_payload(trajectory))
            results.append(ls.run(ls.t + trajectory.duration + 5.0))
    assert np.array_equal(results[0].truth["x"], results[1].truth["x"])
    assert results[0].rms_m == results[1].rms_m


def _bad_payloads(good: dict) -> list[tuple[str, object, str]]:
    """(name, payload, a word the refusal must contain)."""
    s = good["samples"]
    n = len(s["t"])
    t = np.asarray(s["t"])
    slow = 0.05  # |x_o_bound * omega| >= V: the altered heading of Eq. 11 has no solution

    def samples(**changes: list) -> dict:
        return {"samples": {**s, **changes}}

    def turning(v: float, omega: float) -> dict:
        """A consistent circle at speed v and yaw rate omega."""
        r = v / omega
        phase = omega * t
        return {"samples": {"t": t.tolist(), "v": [v] * n, "omega": [omega] * n, "theta": phase.tolist(),
                            "x": (r * np.sin(phase)).tolist(), "y": (r * (1 - np.cos(phase))).tolist()}}

    return [
        ("NaN", samples(v=[*s["v"][:5], math.nan, *s["v"][6:]]), "finite"),
        ("inf", samples(x=[*s["x"][:5], math.inf, *s["x"][6:]]), "finite"),
        ("non-increasing t", samples(t=[*s["t"][:5], s["t"][4], *s["t"][6:]]), "greater than the previous"),
        ("V <= 0", samples(v=[*s["v"][:5], 0.0, *s["v"][6:]]), "must be > 0"),
        ("too fast", samples(v=[1.5] * n), "speed limit"),
        ("yaw rate beyond the vehicle", turning(0.9, 9.0), "yaw-rate limit"),
        ("alpha infeasible", turning(slow, 1.0), "Eq. 11"),
        ("inconsistent", samples(y=[*s["y"][:50], *(np.asarray(s["y"][50:]) + 0.5).tolist()]),
         "inconsistent"),
        ("malformed JSON", '{"samples": {"t": [0, 1,', "malformed JSON at line 1 column"),
        ("wrong types", samples(t="soon"), "must be a list of numbers"),
        ("too many samples", {"samples": {k: [0.0] * 100_001 for k in s}}, "100000"),
        ("too large", " " * 10_000_001, "bytes"),
    ]


def test_refused_uploads_say_why_and_leave_the_running_trajectory_undisturbed() -> None:
    trajectory = circle(0.8, 0.3, laps=0.75)
    good = trajectory_to_payload(trajectory)
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        first = ls.upload(good)
        assert first["accepted"]
        ls.run(ls.t + 1.0)
        for name, payload, word in _bad_payloads(good):
            reply = ls.upload(payload)
            assert reply["accepted"] is False, name
            assert word.lower() in reply["error"].lower(), (name, reply["error"])
            assert ls.loop.trajectory_id == first["id"] and ls.loop.state is BridgeState.TRACKING, name
        result = ls.run(ls.t + trajectory.duration + 10.0)
    assert result.completed and result.rms_m < 0.03
    refused = [e for e in result.events if e.kind == "refused"]
    assert len(refused) == len(_bad_payloads(good))


def test_vehicle_frame_upload_starts_at_the_current_pose() -> None:
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        assert ls.upload(trajectory_to_payload(circle(0.6, 0.3, laps=0.25)))["accepted"]
        result = ls.run(ls.t + 20.0)
        assert result.completed
        pose = ls.loop.telemetry(ls.t)
        relative = trajectory_to_payload(line(0.6, 0.3)) | {"frame": "vehicle"}
        assert ls.upload(relative)["accepted"]
        start = ls.loop.trajectory.start
        expected = (pose["x"], pose["y"], pose["theta"])
        assert (start.x, start.y, start.theta) == pytest.approx(expected, abs=0.02)
        end = ls.loop.trajectory.end
        assert math.hypot(end.x - start.x, end.y - start.y) == pytest.approx(0.6, abs=1e-3)
        assert ls.run(ls.t + 10.0).completed


@pytest.mark.parametrize(
    ("alias", "message", "timeout", "stale_name"),
    [("speeds", TrackSpeeds, 0.05, "belts"), ("gyro", ImuGyro, 0.05, "gyro"),
     ("ground_speed", OdomVelocity, 0.1, "ground_velocity"), ("pose", OdomPose, 0.25, "pose")],
)
def test_silenced_sensor_decelerates_then_faults_braking_after_timeout_plus_hiccup(
        alias: str, message: type, timeout: float, stale_name: str) -> None:
    """Beyond its timeout a silent sensor is a gap: the command decelerates; beyond timeout + hiccup_s it
    is dead: FAULT, braking in that very cycle, within two cycles of the bound."""
    config = SimConfig(ground="concrete", seed=3, faults=(Silence((alias,), start=2.0),))
    sim = Simulator(config)
    bridge_config = default_config()
    hiccup = bridge_config.sensors.hiccup_s
    loop = ControlLoop(bridge_config)
    latency = bridge_config.sensors.pose_latency_s if message is OdomPose else 0.0
    last_sample = -math.inf
    fault_at = None
    held: list[MotorCommand] = []
    for k in range(1, 401):
        now = k * PERIOD
        frames = sim.run_until(now)
        for frame in frames:
            decoded = decode_frame(frame)
            usable = not isinstance(decoded.message, OdomVelocity) or decoded.message.quality > 0
            if isinstance(decoded.message, message) and usable:
                last_sample = frame.timestamp - latency  # the time the sample refers to
        loop.read([(f.timestamp, f) for f in frames])
        loop.update(now)
        out = loop.write(now)
        for frame in out:
            sim.receive(frame)
        if k == 50:
            assert loop.upload(trajectory_to_payload(circle(0.8, 0.3)), now)["accepted"]
        if loop.state is BridgeState.FAULT:
            fault_at = now
            command = decode_frame(out[0]).message
            break
        if loop.gaps.holding:
            held.append(decode_frame(out[0]).message)
    assert fault_at is not None, "no fault"
    assert stale_name in loop.reason
    bound = last_sample + timeout + hiccup
    assert last_sample < 2.0 and bound <= fault_at + 1e-9, "not before timeout + hiccup_s"
    assert fault_at < bound + 2 * PERIOD + 1e-9, "noticed within two cycles"
    assert isinstance(command, MotorCommand) and command.mode is Mode.BRAKE, "braking in that very cycle"
    assert len(held) >= round(hiccup / PERIOD) - 1 and all(c.mode is Mode.DRIVE for c in held)
    speeds = [max(abs(c.left_speed), abs(c.right_speed)) for c in held]
    step = bridge_config.vehicle.max_belt_accel * PERIOD
    assert all(b <= a - step + 2e-3 or b == 0.0 for a, b in itertools.pairwise(speeds)), speeds
    events, _ = loop.drain_events()
    faults = [e for e in events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].level == "ERROR" and faults[0].text.startswith("FAULT")
    assert faults[0].text.count("FAULT") == 1


@pytest.mark.parametrize(("alias", "gap_s"), [("belts", 0.074), ("gyro", 0.074), ("imu", 0.12)])
def test_a_sensor_hiccup_is_counted_and_the_run_finishes_without_fault(alias: str, gap_s: float) -> None:
    """The issue's 74 ms gap (and a 120 ms one of both IMU messages), over the python-can virtual bus."""
    trajectory = figure_eight(1.5, 0.3)
    faults = (Silence((alias,), start=6.0, end=6.0 + gap_s),)
    with Lockstep(SimConfig(ground="concrete", seed=1, faults=faults), default_config(), "predicted") as ls:
        ready(ls)
        start = ls.t
        assert ls.upload(trajectory_to_payload(trajectory))["accepted"] and start < 6.0
        result = ls.run(start + trajectory.duration + 5.0)
        gaps = ls.loop.gaps.as_dict()
    assert result.completed and not result.faults, result.faults
    assert sum(gaps["counts"].values()) >= 1, gaps
    assert gap_s < gaps["longest_ms"] / 1e3 < gap_s + 0.05, gaps
    assert any(e.kind == "gap" and e.level == "WARN" for e in result.events)
    print(f"\n{alias} silent {1e3 * gap_s:.0f} ms mid-run: gaps {gaps}, RMS {1e3 * result.rms_m:.1f} mm, "
          f"max {1e3 * result.max_m:.1f} mm")
    assert result.rms_m < 0.03


def test_crawler_estop_is_a_fault_and_reset_recovers_once_it_is_released() -> None:
    config = SimConfig(ground="concrete", seed=3, faults=(EStop(start=2.0, end=3.0),))
    with Lockstep(config, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        ls.upload(trajectory_to_payload(circle(0.8, 0.3)))
        result = ls.run(2.5)
        assert result.final_state == "FAULT" and "ESTOP" in result.faults[0]
        refused = ls.upload(trajectory_to_payload(line(0.5, 0.3)))
        assert not refused["accepted"] and "reset" in refused["error"]
        ls.run(3.5)  # the e-stop is released at 3.0 s; FAULT stays until reset
        assert ls.loop.state is BridgeState.FAULT
        assert ls.command({"command": "reset"}) == {"accepted": True, "command": "reset", "state": "IDLE"}
        ls.run(4.0)
        assert ls.loop.state is BridgeState.IDLE
        assert ls.upload(trajectory_to_payload(line(0.5, 0.3)))["accepted"]


def test_stop_estop_reset_commands() -> None:
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        ls.upload(trajectory_to_payload(circle(0.8, 0.3)))
        ls.run(ls.t + 1.0)
        assert ls.command({"command": "reset"})["accepted"] is False, "no reset while tracking"
        assert ls.command(b'{"command": "stop"}') == {"accepted": True, "command": "stop", "state": "STOPPED"}
        ls.run(ls.t + 1.0)
        assert ls.loop.state is BridgeState.STOPPED and Mode(ls.loop.last_cycle.mode) is Mode.BRAKE
        assert abs(ls.sim.truth().vx) < 0.01, "braked to standstill"
        assert "send a reset" in ls.upload(trajectory_to_payload(line(0.5, 0.3)))["error"]
        assert ls.command('{"command": "reset"}')["state"] == "IDLE"
        ls.step()
        assert Mode(ls.loop.last_cycle.mode) is Mode.COAST
        assert ls.upload(trajectory_to_payload(line(0.5, 0.3)))["accepted"]
        assert ls.command({"command": "estop"})["state"] == "STOPPED"
        for bad, word in (("{", "JSON"), ('{"command": "fly"}', "stop, estop, reset"), ("[]", "command")):
            reply = ls.command(bad)
            assert reply["accepted"] is False and word in reply["error"]


def test_bad_crc_stale_counter_and_unknown_frames_are_counted_and_ignored() -> None:
    # Bit flips in the CRC-protected messages, and random frames (random IDs, lengths and payloads).
    corrupt = Corrupt(0.05, sensors=("TrackSpeeds", "CrawlerStatus"))
    config = SimConfig(ground="concrete", seed=3, faults=(corrupt, RandomFrames(50.0)))
    trajectory = figure_eight(1.5, 0.3)
    with Lockstep(config, default_config(), "predicted") as ls:
        ready(ls)
        ls.upload(trajectory_to_payload(trajectory))
        result = ls.run(ls.t + trajectory.duration + 10.0)
    frames = ls.loop.frames
    print(f"\nframes by outcome: {dict(frames)}; RMS {1e3 * result.rms_m:.1f} mm")
    assert frames["crc"] > 0 and frames["unknown_id"] > 0 and frames["ok"] > 10 * frames["crc"]
    assert result.completed and not result.faults and result.rms_m < 0.03

    # Replayed frames (a repeated counter) are refused as stale without touching the estimate.
    loop = ControlLoop(default_config())
    sim = Simulator(CONCRETE)
    replayed = 0
    for k in range(1, 101):
        frames_now = sim.run_until(k * PERIOD)
        doubled = []
        for frame in frames_now:
            doubled.append((frame.timestamp, frame))
            if frame.arbitration_id == 0x200:
                doubled.append((frame.timestamp, frame))
                replayed += 1
        loop.read(doubled)
        loop.update(k * PERIOD)
        for out in loop.write(k * PERIOD):
            sim.receive(out)
    assert loop.frames["stale_counter"] == replayed > 50
    garbage = [(1.0, can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False)),
               (1.0, can.Message(arbitration_id=0x200, data=b"\x00\x01", is_extended_id=False)),
               (1.0, can.Message(arbitration_id=0x12345, data=bytes(8), is_extended_id=True))]
    before = dict(loop.frames)
    loop.read(garbage)
    assert loop.frames["unknown_id"] == before.get("unknown_id", 0) + 2
    assert loop.frames["bad_length"] == before.get("bad_length", 0) + 1


def test_frames_out_every_cycle_with_counters_crc_and_a_10_hz_heartbeat() -> None:
    loop = ControlLoop(default_config())
    sim = Simulator(CONCRETE)
    commands, heartbeats = [], []
    for k in range(1, 101):
        now = k * PERIOD
        loop.read([(f.timestamp, f) for f in sim.run_until(now)])
        loop.update(now)
        for frame in loop.write(now):
            decoded = decode_frame(frame)  # valid CRC, or this raises
            (commands if isinstance(decoded.message, MotorCommand) else heartbeats).append(decoded)
            sim.receive(frame)
    assert len(commands) == 100 and len(heartbeats) == 10
    assert [d.counter for d in commands] == [k % 16 for k in range(100)]
    assert all(d.message == MotorCommand(0.0, 0.0, Mode.COAST) for d in commands), "IDLE coasts"
    assert all(d.message == BridgeHeartbeat(BridgeState.IDLE, 1) for d in heartbeats)
    assert sim.rejected_commands == 0 and sim.firmware_state.name != "CMD_TIMEOUT"


def test_telemetry_is_strict_json_with_the_documented_keys() -> None:
    loop = ControlLoop(default_config())
    before_any_frame = loop.telemetry(0.0)
    json.dumps(before_any_frame, allow_nan=False)
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        ls.upload(trajectory_to_payload(circle(0.8, 0.3)))
        ls.run(ls.t + 2.0)
        sample = json.loads(json.dumps(ls.loop.telemetry(ls.t), allow_nan=False))
    for key in ("t", "state", "trajectory_id", "progress", "ready", "x", "y", "theta", "v_ox", "v_oy",
                "omega", "virtual", "error", "cmd", "belt", "loop"):
        assert key in sample, key
    assert sample["state"] == "TRACKING" and 0.0 < sample["progress"] < 1.0
    assert set(sample["virtual"]["predicted"]) == {"x", "y", "tread"}
    assert set(sample["virtual"]["measured"]) == {"x", "y", "tread"}
    assert set(sample["error"]) == {"x", "y", "theta"} and set(sample["cmd"]) >= {"left", "right"}
    assert set(sample["belt"]) == {"left", "right"}
    assert set(sample["loop"]) >= {"period_jitter_ms_p99", "latency_ms", "overruns"}
    assert sample["belt"]["left"] != 0.0 and sample["cmd"]["mode"] == "DRIVE"
    noise = sample["estimator"]["noise_scale"]  # the default noise: the configured figures stand
    assert set(noise) == {"belts", "gyro", "ground_velocity", "pose"}
    assert all(1.0 <= v < 2.0 for v in noise.values())


def test_a_bus_error_is_a_fault_braking_in_the_same_cycle() -> None:
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        ls.upload(trajectory_to_payload(circle(0.8, 0.3)))
        ls.run(ls.t + 1.0)
        ls.loop.note_bus(False, "CanOperationError: bus-off")  # what the service's CanIO reports
        ls.step()
        assert ls.loop.state is BridgeState.FAULT and "bus-off" in ls.loop.reason
        assert Mode(ls.loop.last_cycle.mode) is Mode.BRAKE
        ls.loop.note_bus(True)  # reopened: still FAULT until a reset
        ls.run(ls.t + 0.5)
        assert ls.loop.state is BridgeState.FAULT
        assert ls.command({"command": "reset"})["state"] == "IDLE"


def test_uploads_are_parsed_by_the_yielding_json_scanner_exactly_as_by_json_loads() -> None:
    text = ('{"samples": {"t": [0, 0.5, 1e-3, -2.5E+2], "x": [NaN, Infinity, -Infinity, 1]}, '
            '"frame": "vehicle", "note": "caf\\u00e9 \u00e9", "nested": [{"a": null, "b": true}, []]}')
    raw = text.encode()
    parsed, expected = parse_json_yielding(raw), json.loads(raw)
    assert json.dumps(parsed, sort_keys=True) == json.dumps(expected, sort_keys=True)  # NaN != NaN
    for bad in (b'{"samples": {"t": [0, 1,', b'{"a": 1} trailing', b'\xff\xfe{}'):
        with pytest.raises(ValueError):
            parse_json_yielding(bad)
