"""`vtrack export`: a real demo run (the lockstep demo, its rerun recording and CAN log) written as MCAP and
read back two independent ways, rosbags (its own MCAP reader and CDR decoder, with its stock ROS 2 type
definitions) and mcap's reader with mcap-ros2-support's decoder; a recording cut by SIGKILL; bad input.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from harness.errors import CliError
from station.can_log import ROUNDING_NS, read_can_log
from station.main import main
from station.mcap_file import CAN_FRAME, CAN_FRAME_MSG
from station.recording import Recording, read_recording
from station.ros2_topics import PATH_POSES_MAX, TOPICS

ROOT = Path(__file__).resolve().parents[1]
DEMO_S = 3.0  # seconds of tracking: the demo's figure-eight onto sand, cut short


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(recording, CAN log) of `vtrack demo --duration 3 --can-log`."""
    runs = tmp_path_factory.mktemp("runs")
    log = runs / "can.log"
    assert main(["demo", "--duration", str(DEMO_S), "--log-dir", str(runs), "--can-log", str(log)]) == 0
    (rrd,) = runs.glob("*.rrd")
    return rrd, log


@pytest.fixture(scope="module")
def exported(demo: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    rrd, log = demo
    out = tmp_path_factory.mktemp("mcap") / "run.mcap"
    assert main(["export", str(rrd), "--mcap", str(out), "--can-log", str(log)]) == 0
    return out


def _read_rosbags(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message by topic as (log time ns, decoded), decoded with rosbags' stock ROS 2 Humble
    definitions (and ros2 can_msgs' Frame): a schema that differs from the standard one fails here."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, CAN_FRAME))
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path]) as reader:
        for connection in reader.connections:
            assert connection.msgtype == TOPICS[connection.topic]
            embedded = reader.typestore.fielddefs[connection.msgtype]
            assert embedded == store.fielddefs[connection.msgtype], f"{connection.msgtype}: not the standard"
        for connection, t_ns, raw in reader.messages():
            decoded = store.deserialize_cdr(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((t_ns, decoded))
    return out


def _state_changes(recording: Recording) -> int:
    codes = [round(v) for v in recording.series["/state"].values]
    return sum(1 for i, c in enumerate(codes) if i == 0 or c != codes[i - 1])


def _expected_counts(recording: Recording, log: Path | None) -> dict[str, int]:
    """Messages per topic, from the recording and the CAN log themselves."""
    s = recording.series
    cycles = len(s["/pose/x"].t)
    counts = {"/odom": cycles, "/tf": cycles, "/vtrack/belts": len(s["/belt/cmd/left"].t),
              "/vtrack/virtual/o_prime": len(s["/virtual/predicted/x"].t),
              "/vtrack/virtual/predicted": len(s["/virtual/predicted/x"].t),
              "/vtrack/virtual/predicted_std": len(s["/virtual/predicted_std/x"].t),
              "/vtrack/virtual/measured": len(s["/virtual/measured/x"].t),
              "/vtrack/path/desired": len(s["/world/path/desired"].t),
              "/rosout": len(s["/events"].t) + len(s["/truth/ground"].t),
              "/diagnostics": _state_changes(recording)}
    if log is not None:
        lines = log.read_text().splitlines()
        counts["/from_can_bus"] = sum(line.endswith(" R") for line in lines)
        counts["/to_can_bus"] = sum(line.endswith(" T") for line in lines)
        counts["/vtrack/pose_fix"] = sum(" 221#" in line for line in lines)  # OdomPose
        counts["/imu"] = sum(" 211#" in line for line in lines)  # ImuAccel, each after its gyro frame
    return counts


def _yaw(q: object) -> float:
    return 2.0 * math.atan2(q.z, q.w)  # type: ignore[attr-defined]


def test_rosbags_decodes_every_message_and_the_paths_are_the_recordings(
        demo: tuple[Path, Path], exported: Path) -> None:
    rrd, log = demo
    recording = read_recording(rrd)
    messages = _read_rosbags(exported)
    counts = {topic: len(m) for topic, m in messages.items()}
    paths = {topic: counts.pop(topic) for topic in ("/vtrack/path/estimate", "/vtrack/path/truth")}
    assert counts == _expected_counts(recording, log)
    s = recording.series
    for topic, entity in (("/vtrack/path/estimate", "/pose"), ("/vtrack/path/truth", "/truth")):
        assert paths[topic] == math.ceil(DEMO_S) + 1  # once a second while it grows, and at the end
        *growing, (t_last, last) = messages[topic]
        t = s[f"{entity}/x"].t
        assert t_last == round(t[-1] * 1e9)
        assert [round(p.header.stamp.sec * 1e9 + p.header.stamp.nanosec) for p in last.poses] == \
            [round(v * 1e9) for v in t]
        assert [p.pose.position.x for p in last.poses] == s[f"{entity}/x"].values  # float64, bit for bit
        assert [p.pose.position.y for p in last.poses] == s[f"{entity}/y"].values
        yaw = np.array([_yaw(p.pose.orientation) for p in last.poses])
        theta = np.array(s[f"{entity}/theta"].values)
        assert np.allclose(np.angle(np.exp(1j * (yaw - theta))), 0.0, atol=1e-12)
        assert all(0 < len(m.poses) <= PATH_POSES_MAX for _, m in growing)
        assert all(m.header.frame_id == "odom" for _, m in messages[topic])
    (_, desired), = messages["/vtrack/path/desired"]
    strip = np.asarray(s["/world/path/desired"].values[0][0])
    assert np.array_equal([[p.pose.position.x, p.pose.position.y] for p in desired.poses], strip[:, :2])
    for (t_ns, odom), x, y, vx in zip(messages["/odom"], s["/pose/x"].values, s["/pose/y"].values,
                                      s["/velocity/v_ox"].values, strict=True):
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
        assert (odom.pose.pose.position.x, odom.pose.pose.position.y, odom.twist.twist.linear.x) == (x, y, vx)
        assert odom.header.stamp.sec * 1_000_000_000 + odom.header.stamp.nanosec == t_ns
    tf = messages["/tf"][0][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    belts = messages["/vtrack/belts"][-1][1]
    assert [d.label for d in belts.layout.dim] == ["cmd,speed", "left,right"]
    assert list(belts.data) == [s[f"/belt/{k}/{side}"].values[-1] for k in ("cmd", "speed")
                                for side in ("left", "right")]
    std = messages["/vtrack/virtual/predicted_std"][-1][1]
    assert list(std.data) == [s[f"/virtual/predicted_std/{n}"].values[-1] for n in ("x", "y", "tread")]
    assert 0.0 < std.data[2] < 1.0, "metres, not the recording's centimetres"
    states = [m.status[0].message for _, m in messages["/diagnostics"]]
    assert states[:2] == ["IDLE", "TRACKING"]
    assert any("accepted" in m.msg for _, m in messages["/rosout"])
    fix = messages["/vtrack/pose_fix"][0][1]
    assert fix.header.frame_id == "odom"
    imu = messages["/imu"][0][1]
    assert imu.header.frame_id == "base_link" and imu.orientation_covariance[0] == -1.0
    assert 9.0 < imu.linear_acceleration.z < 10.5  # at rest on level ground
    sent = messages["/to_can_bus"][0][1]
    assert sent.id == 0x100 and sent.dlc == 6 and len(sent.data) == 8  # MotorCommand
    times = [t for m in messages.values() for t, _ in m]
    assert min(times) >= 0 and max(times) <= round(recording.t_last * 1e9)


def test_mcap_reader_and_ros2_decoder_agree_with_rosbags(exported: Path) -> None:
    by_rosbags = _read_rosbags(exported)
    counts: Counter[str] = Counter()
    log_times = []
    with exported.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and reader.get_header().profile == "ros2"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr")
            assert schema.name == TOPICS[channel.topic]
            other_t, other = by_rosbags[channel.topic][counts[channel.topic]]
            assert message.log_time == other_t
            if channel.topic == "/odom":
                assert decoded.pose.pose.position.x == other.pose.pose.position.x
                assert decoded.twist.twist.angular.z == other.twist.twist.angular.z
            elif channel.topic == "/rosout":
                assert (decoded.msg, decoded.level) == (other.msg, other.level)
            elif channel.topic == "/from_can_bus":
                assert (decoded.id, bytes(decoded.data)) == (other.id, bytes(other.data))
            counts[channel.topic] += 1
            log_times.append(message.log_time)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts == {topic: len(m) for topic, m in by_rosbags.items()}
    assert summary.statistics.message_count == sum(counts.values())
    assert log_times == sorted(log_times), "written in time order"
    assert metadata["vtrack"]["vehicle_id"] == "crawler1"


def test_a_recording_cut_by_sigkill_exports_what_was_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The real demo, paced by the wall clock, killed with SIGKILL while it records."""
    runs = tmp_path / "runs"
    child = subprocess.Popen([sys.executable, "-m", "station.main", "demo", "--realtime", "--log-dir",
                              str(runs)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240.0
        written = 0.0
        while written < 1.0:  # a second of vehicle time flushed to the file
            assert child.poll() is None and time.monotonic() < deadline, "the demo ended before it recorded"
            time.sleep(0.2)
            found = list(runs.glob("*.rrd"))
            if found and found[0].stat().st_size > 0:
                try:
                    written = read_recording(found[0]).t_last or 0.0
                except CliError:  # nothing whole written yet
                    written = 0.0
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    (rrd,) = runs.glob("*.rrd")
    recording = read_recording(rrd)
    assert recording.ends_early
    out = tmp_path / "cut.mcap"
    assert main(["export", str(rrd), "--mcap", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vtrack export: warning: {rrd} ends early"), err
    messages = _read_rosbags(out)
    assert len(messages["/odom"]) == len(recording.series["/pose/x"].t) >= 100
    assert {t: n for t, n in _expected_counts(recording, None).items() if n} == {
        t: len(m) for t, m in messages.items() if t not in ("/vtrack/path/estimate", "/vtrack/path/truth")}


def test_a_can_log_cut_mid_line_is_merged_up_to_the_cut(
        demo: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The CAN log's bytes truncated inside a line, as a killed writer leaves it."""
    rrd, log = demo
    text = log.read_text()
    cut = tmp_path / "cut.log"
    cut.write_text(text[: text.index("\n", len(text) // 2) + 12])  # 11 characters into a line
    out = tmp_path / "run.mcap"
    assert main(["export", str(rrd), "--mcap", str(out), "--can-log", str(cut)]) == 0
    err = capsys.readouterr().err.splitlines()
    whole = cut.read_text().count("\n")
    assert len(err) == 1 and err[0].startswith(f"vtrack export: warning: --can-log {cut}: read up to frame "
                                               f"{whole + 1}, which is malformed"), err
    messages = _read_rosbags(out)
    assert len(messages["/from_can_bus"]) + len(messages["/to_can_bus"]) == whole


def test_wall_clock_stamps_of_received_frames_are_placed_in_vehicle_time(
        demo: tuple[Path, Path], tmp_path: Path) -> None:
    """The service's log: frames received stamped by the kernel's wall clock, the ones sent by its loop."""
    rrd, log = demo
    offset = read_recording(rrd).wall_offset_s
    assert offset is not None and offset > 1e9
    wall = tmp_path / "wall.log"
    frames = list(can.LogReader(log))
    with can.Logger(wall) as writer:
        for msg in frames:
            if msg.is_rx:
                msg.timestamp += offset
            writer.on_message_received(msg)
    out = tmp_path / "wall.mcap"
    assert main(["export", str(rrd), "--mcap", str(out), "--can-log", str(wall)]) == 0
    received = [t for t, _ in _read_rosbags(out)["/from_can_bus"]]
    expected = sorted(round(m.timestamp * 1e9) for m in can.LogReader(log) if m.is_rx)
    assert np.allclose(received, expected, rtol=0, atol=2e3)  # the .log's microseconds, at 1.8e9 s


def test_frames_from_before_the_vehicle_clock_are_left_out_with_a_warning(
        demo: tuple[Path, Path], tmp_path: Path) -> None:
    """A wall stamp before the vehicle clock's start has no ROS time: left out and counted, not a traceback;
    one within the offset's float rounding of the start is placed at 0."""
    rrd, log = demo
    offset = read_recording(rrd).wall_offset_s
    assert offset is not None
    first = next(iter(can.LogReader(log)))
    wall = tmp_path / "early.log"
    with can.Logger(wall) as writer:
        for t in (offset - 1.0, offset - 2e-7, offset + 0.5):
            writer.on_message_received(can.Message(timestamp=t, arbitration_id=first.arbitration_id,
                                                   data=first.data, is_extended_id=first.is_extended_id))
    read = read_can_log(wall, offset)
    # The .log keeps microseconds: 0.2 us before the start is written as the start's microsecond,
    # which lies up to 0.5 us either side of it (before: placed at 0; after: where it lies).
    (first_ns, _), (later_ns, _) = read.frames
    assert 0 <= first_ns <= ROUNDING_NS and abs(later_ns - 500_000_000) <= ROUNDING_NS
    assert read.warnings == [f"--can-log {wall}: 1 frames from before the vehicle clock started left out"]


def test_bad_input_is_one_line_with_the_exit_code(
        demo: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rrd, _ = demo
    out = tmp_path / "x.mcap"
    cases = [
        (["export", str(tmp_path / "absent.rrd"), "--mcap", str(out)], 1,
         f"{tmp_path / 'absent.rrd'}: no such recording"),
        (["export", str(rrd), "--latest", str(tmp_path), "--mcap", str(out)], 2,
         "give either RUN.rrd or --latest [DIR]"),
        (["export", "--latest", str(tmp_path), "--mcap", str(out)], 1,
         f"--latest: no .rrd recording under {tmp_path}"),
        (["export", str(rrd), "--mcap", str(tmp_path / "x.bag")], 2,
         f"--mcap {tmp_path / 'x.bag'}: the file name must end in .mcap"),
        (["export", str(rrd), "--mcap", str(tmp_path / "no" / "x.mcap")], 1,
         f"--mcap {tmp_path / 'no' / 'x.mcap'}: no such directory {tmp_path / 'no'}"),
        (["export", str(rrd), "--mcap", str(out), "--can-log", str(tmp_path / "absent.log")], 1,
         f"--can-log {tmp_path / 'absent.log'}: no such file"),
        (["export", str(rrd), "--mcap", str(out), "--can-log", str(rrd)], 1,
         f"--can-log {rrd}: cannot read: No read support for unknown log format \".rrd\""),
    ]
    for argv, code, message in cases:
        assert main(argv) == code, argv
        assert capsys.readouterr().err == f"vtrack export: error: {message}\n"
        assert not out.exists()
    out.write_bytes(b"keep")
    assert main(["export", str(rrd), "--mcap", str(out)]) == 1
    assert capsys.readouterr().err == f"vtrack export: error: --mcap {out}: exists (--force replaces it)\n"
    assert out.read_bytes() == b"keep"
    assert main(["export", str(rrd), "--mcap", str(out), "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert not list(tmp_path.glob(".*.part")), "no partial file left"
    runs = tmp_path / "runs"
    assert main(["demo", "--log-dir", str(runs), "--can-log", str(tmp_path / "can.pcap")]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"vtrack demo: error: --can-log {str(tmp_path / 'can.pcap')!r}: unknown format '.pcap'; "
        "use .blf, .asc, .log")
    assert not runs.exists(), "no recording without its CAN log"
    with pytest.raises(SystemExit) as exc:
        main(["export", "--help"])
    assert exc.value.code == 0
    assert "--can-log FILE" in capsys.readouterr().out


@pytest.mark.slow
def test_the_vehicle_services_can_log_lines_up_with_its_recording(tmp_path: Path) -> None:
    """vtrack-bridge --log-dir --can-log against vtrack-sim on udp_multicast: received frames carry the
    kernel's wall clock, sent ones the wall clock at sending; both land in vehicle time beside the
    recording's cycles (the first command to move, on the bus and in the recording)."""
    from firmware_protocol.codec import decode
    from harness.testbench import TOLERANT_SENSORS_TOML, Bench
    from vtrack.paths import line
    from vtrack.payload import trajectory_to_payload

    config = tmp_path / "bridge.toml"
    config.write_text(TOLERANT_SENSORS_TOML)
    log = tmp_path / "can.log"
    with Bench(tmp_path, bridge_args=["--log-dir", str(tmp_path), "--can-log", str(log),
                                      "--config", str(config)]) as bench:
        bench.start()
        bench.wait_ready()
        trajectory = line(0.6, 0.3)
        assert bench.upload(trajectory_to_payload(trajectory))["accepted"]
        assert bench.wait_state(["FINISHED", "FAULT", "STOPPED"], trajectory.duration + 20.0)["state"] == \
            "FINISHED", bench.log_tail()
        bench.kill_bridge(signal.SIGTERM)
        assert bench.bridge is not None and bench.bridge.wait(60) == 0
    (rrd,) = tmp_path.glob("crawler1-*.rrd")
    out = tmp_path / "run.mcap"
    assert main(["export", str(rrd), "--mcap", str(out), "--can-log", str(log)]) == 0
    recording = read_recording(rrd)
    messages = _read_rosbags(out)
    assert len(messages["/to_can_bus"]) + len(messages["/from_can_bus"]) == len(log.read_text().splitlines())
    commands = [(t, decode(m.id, bytes(m.data[:m.dlc])).message) for t, m in messages["/to_can_bus"]
                if m.id == 0x100]
    on_bus = next(t for t, c in commands if c.left_speed != 0.0) / 1e9
    cmd = recording.series["/belt/cmd/left"]
    recorded = next(t for t, v in zip(cmd.t, cmd.values, strict=True) if v != 0.0)
    print(f"\nfirst moving command: on the bus {on_bus:.4f} s, recorded {recorded:.4f} s of vehicle time "
          f"({1e3 * (on_bus - recorded):+.1f} ms)")
    assert abs(on_bus - recorded) < 0.05
    received = [t for t, _ in messages["/from_can_bus"]]
    assert 0.0 <= received[0] / 1e9 < recording.t_first + 1.0, "the bus is heard from the service's start"
