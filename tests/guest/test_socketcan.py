"""SocketCAN end to end, in the guest: vtrack-bridge on can0 through python-can's socketcan interface, the
crawler stand-in behind can0's USB-CAN adapter (slcan; tools/vm.py), a figure-eight over zenoh (guest
loopback) to FINISHED, and can-utils as the independent client: candump's capture decodes against the
DBC, a bad-CRC frame from cansend is counted and ignored, canplayer replays the service's --can-log onto
vcan0 for `vtrack doctor`.

One run of the bench serves the module (a start costs a minute of imports under TCG); the tests judge
its artefacts. Margins, no timings judged: the guest is emulated and shares a loaded host."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_protocol.buscheck import BusCheck
from firmware_protocol.codec import MESSAGE_IDS, RATES_HZ, encode_frame
from firmware_protocol.messages import MotorCommand, TrackSpeeds
from harness.testbench import ROOT, Bench, realtime_process
from tests.guest.conftest import (
    CAN0,
    GUEST_RATE_HZ,
    STARTUP_S,
    crawler_bench,
    crawler_pose,
    guest_bridge_toml,
    ip,
    phase,
    placed_errors,
    socketcan_env,
)
from vtrack.paths import figure_eight
from vtrack.payload import trajectory_to_payload

CANDUMP_PRIORITY = 60  # above the service's threads (40/50): candump must not lose frames to them


@dataclass
class Run:
    workdir: Path
    end: dict
    rms_m: float
    truth_rows: int
    duration_s: float
    doctor: subprocess.CompletedProcess[str]
    doctor_report: dict
    frames_before: dict
    frames_after: dict
    capture: list[can.Message]  # candump -L can0 of the whole run
    can_log: list[can.Message]  # the service's --can-log (candump format)
    bad_crc: can.Message


def _doctor(env: dict[str, str], json_path: Path,
            duration_s: float = 5.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "station.main", "doctor", "--duration", str(duration_s),
                           "--json", str(json_path)], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=STARTUP_S)


def _threads(bench: Bench, path: Path) -> None:
    """Each thread of the service with its policy, priority and CPU share (ps), kept with the run's
    artefacts: what starved what in an emulated guest."""
    assert bench.bridge is not None
    ps = ["ps", "-L", "-o", "pid,tid,cls,rtprio,pcpu,time,comm", "-p", str(bench.bridge.pid)]
    path.write_text(subprocess.run(ps, capture_output=True, text=True).stdout)


def _bad_crc_frame() -> can.Message:
    """A TrackSpeeds frame whose CRC byte is wrong (everything else valid)."""
    good = encode_frame(TrackSpeeds(0.1, 0.1), 3, 0.0)
    data = bytearray(good.data)
    data[-1] ^= 0x5A
    return can.Message(arbitration_id=good.arbitration_id, data=bytes(data), is_extended_id=False)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    workdir = tmp_path_factory.mktemp("socketcan")
    capture_path, log_path = workdir / "candump.log", workdir / "can-log.log"
    config = workdir / "bridge.toml"
    config.write_text(guest_bridge_toml())
    candump = subprocess.Popen(["chrt", "-f", str(CANDUMP_PRIORITY), "candump", "-L", CAN0],
                               stdout=open(capture_path, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
    trajectory = figure_eight(1.5, 0.3)
    bad = _bad_crc_frame()
    try:
        with crawler_bench(workdir, ["--config", str(config), "--rate", str(GUEST_RATE_HZ),
                                     "--can-log", str(log_path)]) as bench:
            bench.env.update(socketcan_env(CAN0))
            started = time.monotonic()
            bench.start_bridge()
            bench.wait_ready(STARTUP_S)
            phase("the service ready", started)
            _threads(bench, workdir / "threads-ready.txt")
            before = bench.wait_telemetry(lambda s: True, 30.0)["frames"]
            cansend = f"{bad.arbitration_id:03X}#{bytes(bad.data).hex().upper()}"
            subprocess.run(["cansend", CAN0, cansend], check=True)
            accepted_at = time.time()
            pose = crawler_pose(bench, accepted_at)
            reply = bench.upload(trajectory_to_payload(trajectory) | {"frame": "vehicle"})
            assert reply["accepted"], reply
            tracking = bench.wait_status(lambda s: s["state"] == "TRACKING", 60.0, after=accepted_at)
            phase("TRACKING", started)
            end = bench.wait_state(["FINISHED", "FAULT", "STOPPED"], trajectory.duration + 120.0)
            phase(end["state"], started)
            after = bench.wait_telemetry(lambda s: True, 30.0)["frames"]
            # The doctor after the run: its start (imports over 9p) delayed the service's frames by ~1 s.
            doctor = _doctor(bench.env, workdir / "doctor.json")
            phase(f"vtrack doctor exit {doctor.returncode}", started)
            errors = placed_errors(bench, trajectory, pose, tracking["wall"])
            _threads(bench, workdir / "threads-end.txt")
            assert bench.bridge is not None
            bench.kill_bridge(15)  # SIGTERM: the --can-log is flushed and closed
            bench.bridge.wait(120)
    finally:
        candump.terminate()
        candump.wait(10)
    yield Run(workdir, end, float(np.sqrt(np.mean(errors**2))) if errors.size else float("nan"), errors.size,
              trajectory.duration, doctor, json.loads((workdir / "doctor.json").read_text()), before, after,
              list(can.LogReader(capture_path)), list(can.LogReader(log_path)), bad)


def test_figure_eight_on_socketcan_can0(run: Run) -> None:
    """The test that skipped on the host (no SocketCAN there): the service on can0, FINISHED."""
    print(f"\nSocketCAN figure-eight at {GUEST_RATE_HZ:g} Hz in the guest: {run.end['state']}, RMS "
          f"{1e3 * run.rms_m:.1f} mm over {run.truth_rows} truth rows; loop {run.end['loop']}")
    assert run.end["state"] == "FINISHED", run.end.get("reason")
    assert run.truth_rows > 0.9 * 100 * run.duration_s
    assert run.rms_m < 0.05


def test_vtrack_doctor_on_can0_finds_the_crawler_healthy(run: Run) -> None:
    print(run.doctor.stdout, run.doctor.stderr)
    assert run.doctor.returncode == 0, run.doctor.stderr
    assert run.doctor_report["problems"] == [] and run.doctor_report["crawler"]["state"] != "FAULT"


def _known(frames: list[can.Message]) -> list[can.Message]:
    ids = set(MESSAGE_IDS.values())
    return [m for m in frames if m.arbitration_id in ids and not m.is_error_frame]


def test_candumps_capture_decodes_against_the_dbc_with_valid_counters_and_crc(run: Run) -> None:
    check = BusCheck()
    injected = 0
    for msg in run.capture:
        if msg.arbitration_id == run.bad_crc.arbitration_id and bytes(msg.data) == bytes(run.bad_crc.data):
            injected += 1
            continue
        check.observe(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id,
                      remote=msg.is_remote_frame)
    report = check.report(run.capture[-1].timestamp - run.capture[0].timestamp)
    counts = {name: m["count"] for name, m in report["messages"].items()}
    print(f"\ncandump -L {CAN0}: {len(run.capture)} frames, {injected} injected bad-CRC; per message "
          f"{counts}")
    assert injected == 1
    assert report["unknown_ids"] == {}
    for name, m in report["messages"].items():
        assert m["count"] > 0, name
        assert (m["crc_errors"], m["out_of_range"], m["bad_length"]) == (0, 0, 0), (name, m)
        assert (m["counter_repeats"], m["counter_skips"]) == (0, 0), (name, m)


def test_motor_command_runs_at_the_configured_control_rate(run: Run) -> None:
    """The median interval of MotorCommand in the capture (kernel timestamps) against the rate the guest
    runs the loop at (GUEST_RATE_HZ), +-20 %, as `vtrack doctor` judges the crawler's messages. The DBC's
    GenMsgCycleTime is what a real vehicle computer must hold (the loop's default rate, checked on the
    host); an emulated guest is too slow to be judged against it (docs/bridge.md, "On a vehicle computer")."""
    stamps = [m.timestamp for m in run.capture if m.arbitration_id == MESSAGE_IDS[MotorCommand]]
    median = statistics.median(np.diff(stamps))
    print(f"\nMotorCommand: {len(stamps)} frames, median interval {1e3 * median:.2f} ms "
          f"(loop at {GUEST_RATE_HZ:g} Hz; DBC {1e3 / RATES_HZ[MotorCommand]:g} ms on a vehicle computer)")
    assert median == pytest.approx(1.0 / GUEST_RATE_HZ, rel=0.2)


def test_a_bad_crc_frame_from_cansend_is_counted_and_ignored(run: Run) -> None:
    print(f"\nframes before {run.frames_before}\nframes after {run.frames_after}")
    assert run.frames_after.get("crc", 0) - run.frames_before.get("crc", 0) == 1
    assert run.end["state"] == "FINISHED"


def test_can_log_on_socketcan_writes_each_frame_once_with_sent_frames_tx(run: Run) -> None:
    """The service's log against candump's: within the log's time span the same frames, once each; the
    service's own messages (MotorCommand, BridgeHeartbeat) marked Tx, the crawler's Rx."""
    own = {MESSAGE_IDS[cls] for cls in MESSAGE_IDS if cls.__name__ in ("MotorCommand", "BridgeHeartbeat")}
    log, capture = _known(run.can_log), _known(run.capture)
    start, stop = log[0].timestamp, log[-1].timestamp
    window = [m for m in capture if start + 0.5 <= m.timestamp <= stop - 0.5]
    logged = Counter((m.arbitration_id, bytes(m.data)) for m in log)
    seen = Counter((m.arbitration_id, bytes(m.data)) for m in window)
    missing = seen - logged
    directions = Counter((m.arbitration_id in own, m.is_rx) for m in log)
    print(f"\n--can-log: {len(log)} frames ({directions}); candump in its span: {len(window)}; "
          f"missing {sum(missing.values())}")
    assert not missing, list(missing.items())[:5]
    assert all(m.is_rx != (m.arbitration_id in own) for m in log), directions
    previous: dict[int, bytes] = {}
    duplicates = 0
    for m in log:  # a frame logged twice is its ID's previous frame again (counter and CRC included)
        duplicates += previous.get(m.arbitration_id) == bytes(m.data)
        previous[m.arbitration_id] = bytes(m.data)
    assert duplicates == 0, "no frame logged twice"


def test_canplayer_replays_the_can_log_onto_vcan0_and_the_doctor_reads_it(run: Run) -> None:
    """The service's candump-format log, played back with can-utils onto vcan0 (nothing else running),
    heard by `vtrack doctor` as the crawler's traffic."""
    subprocess.run(["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, check=False)
    ip("link", "set", "vcan0", "up")
    log_path = run.workdir / "can-log.log"
    player = subprocess.Popen(["canplayer", "-I", str(log_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        realtime_process(player.pid, CANDUMP_PRIORITY)
        doctor = _doctor({**os.environ, **socketcan_env("vcan0")}, run.workdir / "replayed.json", 3.0)
    finally:
        player.terminate()
        player.wait(10)
    report = json.loads((run.workdir / "replayed.json").read_text())
    counts = {name: m["count"] for name, m in report["messages"].items()}
    print(f"\ndoctor on the replay: exit {doctor.returncode}, {counts}\n{doctor.stdout}{doctor.stderr}")
    assert all(counts[name] > 0 for name in counts), counts
    assert all(m["crc_errors"] == 0 for m in report["messages"].values())
    assert doctor.returncode == 0, report["problems"]
