"""`vtrack review`: a run's summary read back from rerun recordings, and rerun's web viewer served.

The recordings are written here with rerun's own API following the recording schema (docs/bridge.md),
and with the vehicle service's real recorder (bridge.recorder.Recorder).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

from bridge.recorder import Recorder
from harness.benchrun import RunSpec, run_lockstep
from harness.testbench import free_tcp_port
from recording.records import CycleRecord, DesiredPath, Event
from recording.truth import TruthSample
from sim.truth import TruthRecording
from station.main import main

ROOT = Path(__file__).resolve().parents[1]
T = np.round(np.arange(0.0, 10.0, 0.01), 2)  # vehicle time (s), 100 Hz
# IDLE until 1 s, trajectory 0001-a until 5 s, trajectory 0002-b until 8 s, FAULT until 9 s, then IDLE
STATE = np.select([T < 1.0, T < 8.0, T < 9.0], [0, 1, 4], default=0)
TRACKING = (T >= 1.0) & (T < 8.0)
ERROR = np.where(T < 5.0, 0.01, 0.03)  # position error (m) while tracking


def write_schema_recording(path: Path, *, blueprint: bool = True) -> None:
    """A run as the vehicle service records it, written with rerun's own API."""
    rec = rr.RecordingStream("vtrack")
    rec.save(path, default_blueprint=rrb.Blueprint(rrb.TimeSeriesView(origin="error")) if blueprint else None)
    rec.send_property(
        "vtrack",
        rr.AnyValues(vehicle_id="crawler3", strategy="predicted", trajectory_ids=["0001-a", "0002-b"]),
    )

    def scalars(entity: str, times: np.ndarray, values: np.ndarray) -> None:
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn("vehicle_time", duration=times)],
            columns=rr.Scalars.columns(scalars=values.astype(float)),
        )

    scalars("state", T, STATE)  # errors in cm and deg, as the schema has them
    scalars("error/position_cm", T[TRACKING], 100.0 * ERROR[TRACKING])
    scalars("error/x_cm", T[TRACKING], 100.0 * ERROR[TRACKING])
    scalars("error/y_cm", T[TRACKING], 0.0 * T[TRACKING])
    scalars("error/heading_deg", T[TRACKING], np.full(TRACKING.sum(), math.degrees(0.02)))
    scalars("belt/cmd/left", T, 0.2 + 0.0 * T)
    rec.send_columns(
        "world/path/actual",
        indexes=[rr.TimeColumn("vehicle_time", duration=T)],
        columns=rr.Points2D.columns(positions=np.column_stack((T, 0.0 * T))),
    )
    for t, level, text in [
        (1.0, rr.TextLogLevel.INFO, "IDLE -> TRACKING: trajectory 0001-a accepted"),
        (8.0, rr.TextLogLevel.ERROR, "FAULT: TRACKING -> FAULT: belts silent for 0.06 s"),
        (9.0, rr.TextLogLevel.INFO, "FAULT -> IDLE: reset command"),
    ]:
        rec.set_time("vehicle_time", duration=t)
        rec.log("events", rr.TextLog(text, level=level))
    for t in (1.0, 5.0):
        rec.set_time("vehicle_time", duration=t)
        rec.log("world/path/desired", rr.LineStrips2D([[[0.0, 0.0], [1.0, 0.0]]]))
    rec.flush()
    rec.disconnect()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "crawler3-20260101T000000Z.rrd"
    write_schema_recording(path)
    return path


def rms(values: np.ndarray) -> float:
    return math.sqrt(float(np.mean(values**2)))


def test_summary_of_a_schema_recording(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["review", str(recording), "--summary"]) == 0
    overall = rms(ERROR[TRACKING])
    assert capsys.readouterr().out.splitlines() == [
        f"recording    {recording}",
        "vehicle      crawler3   strategy predicted",
        "duration     9.99 s of vehicle time (0.00 to 9.99 s)",
        "states       IDLE 0.00 s -> TRACKING 1.00 s -> FAULT 8.00 s -> IDLE 9.00 s",
        "time in      IDLE 1.99 s, TRACKING 7.00 s, FAULT 1.00 s",
        "trajectory   0001-a from 1.00 s: RMS 1.00 cm, max 1.00 cm, heading RMS 1.15 deg over 400 cycles",
        "trajectory   0002-b from 5.00 s: RMS 3.00 cm, max 3.00 cm, heading RMS 1.15 deg over 300 cycles",
        f"error        RMS {100 * overall:.2f} cm, max 3.00 cm, heading RMS 1.15 deg over 700 cycles",
        "truth        none: only a simulated run in lockstep (vtrack demo) records the ground truth",
        "faults       1",
        "      8.00 s  FAULT: TRACKING -> FAULT: belts silent for 0.06 s",
        "events       3",
    ]


def test_summary_as_json(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["review", str(recording), "--summary", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["error"]["rms_m"] == pytest.approx(rms(ERROR[TRACKING]))
    assert summary["error"]["samples"] == int(TRACKING.sum())
    assert summary["time_in_state_s"] == pytest.approx({"IDLE": 1.99, "TRACKING": 7.0, "FAULT": 1.0})
    assert summary["faults"] == [[8.0, "FAULT: TRACKING -> FAULT: belts silent for 0.06 s"]]
    assert [t[0] for t in summary["trajectories"]] == ["0001-a", "0002-b"]


def write_service_recording(path: Path, cycles: int = 300, *, paced: bool = False) -> list[float]:
    """A run recorded by the vehicle service's own recorder: IDLE, tracking 0001-abcd from 0.5 s to
    2.5 s, FINISHED; the position errors (m) of the tracked cycles. `paced`: written over several
    batches, as a real run is."""
    recorder = Recorder(path, vehicle_id="crawler1", strategy="naive", batch_s=0.05)
    errors = []
    for k in range(cycles):
        t = 0.01 * k
        tracking = 50 <= k < 250
        error = (0.002 * (k % 7), -0.001 * (k % 5), 0.01) if tracking else None
        if k == 50:
            recorder.desired_path(DesiredPath(t, "0001-abcd", np.array([[0.0, 0.0], [1.0, 0.0]])))
            recorder.event(Event(t, "INFO", "IDLE -> TRACKING: trajectory 0001-abcd accepted", "state"))
        if k == 250:
            recorder.event(Event(t, "INFO", "TRACKING -> FINISHED: end reached", "state"))
        if error:
            errors.append(math.hypot(error[0], error[1]))
        if paced and k % 50 == 0:
            time.sleep(0.1)
        recorder.record(
            CycleRecord(
                t=t,
                state=1 if tracking else (2 if k >= 250 else 0),
                x=0.0,
                y=0.0,
                theta=0.0,
                v_ox=0.2,
                v_oy=0.0,
                omega=0.0,
                belt_left=0.2,
                belt_right=0.2,
                cmd_left=0.2,
                cmd_right=0.2,
                mode=1,
                saturated=False,
                predicted=(0.0, 0.0, 0.25),
                virtual_centre=(0.0, 0.0),
                measured=None,
                sphere=None,
                desired=(0.0, 0.0, 0.0) if tracking else None,
                error=error,
                period_ms=10.0,
                latency_ms=1.0,
            )
        )
    recorder.close()
    assert recorder.failed is None
    return errors


def test_summary_of_the_vehicle_services_own_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "crawler1-20260101T000000Z.rrd"
    errors = write_service_recording(path)
    assert main(["review", str(path), "--summary"]) == 0
    out = capsys.readouterr().out.splitlines()
    expected_rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    assert out[1] == "vehicle      crawler1   strategy naive"
    assert out[3] == "states       IDLE 0.00 s -> TRACKING 0.50 s -> FINISHED 2.50 s"
    assert out[5].startswith(
        f"trajectory   0001-abcd from 0.50 s: RMS {100 * expected_rms:.2f} cm, "
        f"max {100 * max(errors):.2f} cm, heading RMS 0.57 deg over 200 cycles"
    )
    assert out[8] == "faults       none"


def test_summary_of_a_run_that_never_tracked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "idle.rrd"
    rec = rr.RecordingStream("vtrack")
    rec.save(path)
    rec.send_columns(
        "belt/cmd/left",
        indexes=[rr.TimeColumn("vehicle_time", duration=[0.5, 1.5])],
        columns=rr.Scalars.columns(scalars=[0.0, 0.0]),
    )
    rec.flush()
    rec.disconnect()
    assert main(["review", str(path), "--summary"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"recording    {path}",
        "vehicle      not named: the recording has no vtrack properties (vehicle_id, strategy)",
        "duration     1.00 s of vehicle time (0.50 to 1.50 s)",
        "states       none recorded",
        "error        no tracking-error samples",
        "truth        none: only a simulated run in lockstep (vtrack demo) records the ground truth",
        "faults       none",
        "events       0",
    ]


def test_summary_of_a_simulated_run_gives_the_true_and_the_estimation_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A lockstep run records the simulator's truth beside the estimate and the desired pose."""
    path = tmp_path / "sim.rrd"
    rec = rr.RecordingStream("vtrack")
    rec.save(path)
    t = np.round(np.arange(1.0, 3.0, 0.01), 2)
    desired = np.column_stack([0.3 * t, np.zeros_like(t), np.full_like(t, 3.1)])
    truth = desired + np.array([0.003, 0.004, 0.1])  # 0.5 cm off; the heading crosses +-pi (0.1 rad)
    truth[:, 2] = np.angle(np.exp(1j * truth[:, 2]))
    pose = truth + np.array([0.0, 0.001, -0.002])
    # The simulator's clock (steps / rate) and the loop's (k * period) may differ in the last bit.
    for entity, times, rows in (("desired", t, desired), ("truth", t - 1e-12, truth), ("pose", t, pose)):
        for i, name in enumerate(("x", "y", "theta")):
            rec.send_columns(f"{entity}/{name}", indexes=[rr.TimeColumn("vehicle_time", duration=times)],
                             columns=rr.Scalars.columns(scalars=rows[:, i]))
    rec.flush()
    rec.disconnect()
    assert main(["review", str(path), "--summary"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert ("true error   RMS 0.50 cm, max 0.50 cm, heading RMS 5.73 deg over 200 cycles "
            "(ground truth against desired)") in out
    assert ("estimate     RMS 0.10 cm, max 0.10 cm, heading RMS 0.11 deg over 200 cycles "
            "(state estimate against ground truth)") in out


def test_summary_gives_the_parameter_errors_when_the_truth_is_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The true virtual robot (x_o' 3 cm, y_o' 0, T' 0.40 m, turning at 0.5 rad/s) against the recorded
    ones: the controller's 1 cm / 0 / 2 cm off, Eq. 6's 0.5 cm / 1 cm / 0 off."""
    path = tmp_path / "sim.rrd"
    rec = rr.RecordingStream("vtrack")
    rec.save(path)
    t = np.round(np.arange(1.0, 3.0, 0.01), 2)
    one = np.ones_like(t)
    w = 0.5 * one
    series = {"truth/virtual/x": 0.03 * one, "truth/virtual/y": 0 * one, "truth/virtual/tread": 0.4 * one,
              "truth/velocity/omega": w,
              "virtual/predicted/x": 0.04 * one, "virtual/predicted/y": 0 * one,
              "virtual/predicted/tread": 0.38 * one, "virtual/measured/x": 0.035 * one,
              "virtual/measured/y": 0.01 * one, "virtual/measured/tread": 0.4 * one}
    for entity, values in series.items():
        rec.send_columns(entity, indexes=[rr.TimeColumn("vehicle_time", duration=t)],
                         columns=rr.Scalars.columns(scalars=values))
    rec.flush()
    rec.disconnect()
    assert main(["review", str(path), "--summary"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert ("parameters   x_o' 1.00 cm, y_o' 0.00 cm, T' 2.00 cm RMS (the controller's virtual robot against "
            "the truth, 200 cycles turning)") in out
    assert (" " * 13 + "x_o' 0.50 cm, y_o' 1.00 cm, T' 0.00 cm RMS (raw paper Eq. 6 on the estimate "
            "against the truth, 200 cycles turning)") in out


def test_bad_recordings_and_options_are_one_line_errors(
    tmp_path: Path, recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["review", str(tmp_path / "absent.rrd"), "--summary"]) == 1
    assert capsys.readouterr().err == f"vtrack review: error: {tmp_path / 'absent.rrd'}: no such recording\n"
    text = tmp_path / "text.rrd"
    text.write_text("not a recording")
    assert main(["review", str(text), "--summary"]) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith(f"vtrack review: error: {text}: not a readable rerun recording")
        and err.count("\n") == 1
    )
    assert main(["review", str(recording), "--json"]) == 1
    assert capsys.readouterr().err == "vtrack review: error: --json goes with --summary\n"


def test_the_native_viewer_needs_a_display(
    recording: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["review", str(recording)]) == 1
    assert capsys.readouterr().err == (
        "vtrack review: error: no display for the native rerun viewer "
        "(DISPLAY is not set): use --web or --summary\n"
    )



def test_a_recording_cut_mid_message_is_reviewed_up_to_the_cut(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = tmp_path / "whole.rrd"
    write_service_recording(whole, paced=True)
    data = whole.read_bytes()
    starts, offset = [], 12  # rerun's framing: a header, then (kind u64, length u64, payload) messages
    while offset + 16 <= len(data):
        starts.append(offset)
        offset += 16 + struct.unpack_from("<QQ", data, offset)[1]
    cut = tmp_path / "cut.rrd"
    size = starts[len(starts) // 2] + 20  # inside a message half way through the run
    cut.write_bytes(data[:size])
    assert main(["review", str(cut), "--summary"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].strip().startswith("ENDS EARLY: no end-of-stream marker")
    assert out[2] == "vehicle      crawler1   strategy naive"
    duration = float(out[3].split()[1])
    assert 0.0 < duration < 2.99, "what was written before the cut, not the whole run"
    assert cut.stat().st_size == size, "the file itself is left as it is"
    assert main(["review", str(whole), "--summary"]) == 0
    assert "ENDS EARLY" not in capsys.readouterr().out


def test_a_service_killed_mid_run_leaves_a_recording_that_is_reviewed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGKILL while recording: no end-of-stream marker, and what was flushed before is reported."""
    path = tmp_path / "killed.rrd"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from bridge.recorder import Recorder
        from recording.records import Event
        recorder = Recorder({str(path)!r}, vehicle_id="crawler9", strategy="predicted", batch_s=0.05)
        recorder.event(Event(0.0, "INFO", "started", "command"))
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_bridge_recorder import _record
        k = 0
        while True:
            recorder.record(_record(k / 64))
            k += 1
            if k == 200:
                print("recording", flush=True)
            time.sleep(0.002)
        """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline() == "recording\n"
        time.sleep(0.5)  # a few batches flushed to the file
    finally:
        child.kill()
        child.wait(timeout=20)
    assert main(["review", str(path), "--summary"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "ENDS EARLY" in out[1]
    assert out[2] == "vehicle      crawler9   strategy predicted"
    assert float(out[3].split()[1]) > 1.0  # >= 200 cycles of 1/64 s were written before the kill


def test_a_recording_of_another_application_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """vtrack-sim --rerun writes the truth alone, as application vtrack-sim: not a run to review."""
    path = tmp_path / "truth.rrd"
    truth = TruthRecording(path, batch=2)
    for k in range(4):
        truth.write(TruthSample(0.01 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan,
                                math.nan, "concrete"), 0.0)
    truth.close()
    assert main(["review", str(path), "--summary"]) == 1
    err = capsys.readouterr().err
    assert err == (f"vtrack review: error: {path}: a recording of application 'vtrack-sim', not a vtrack run "
                   "recording (application 'vtrack', written by vtrack-bridge or vtrack demo); open it with "
                   "rerun itself\n")


def test_a_recording_without_samples_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "empty.rrd"
    rec = rr.RecordingStream("vtrack")
    rec.save(path)
    rec.send_property("vtrack", rr.AnyValues(vehicle_id="crawler1", strategy="naive"))
    rec.flush()
    rec.disconnect()
    assert main(["review", str(path), "--summary"]) == 1
    assert capsys.readouterr().err == (
        f"vtrack review: error: {path}: a vtrack recording without any sample on the vehicle_time timeline "
        "(the run ended before its first cycle was written)\n")


def test_latest_reviews_the_newest_recording_under_a_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = tmp_path / "runs"
    (runs / "older").mkdir(parents=True)
    write_schema_recording(runs / "older" / "crawler3-20260101T000000Z.rrd")
    newest = runs / "crawler1-20260102T000000Z.rrd"
    write_service_recording(newest)
    os.utime(runs / "older" / "crawler3-20260101T000000Z.rrd", (1e9, 1e9))
    assert main(["review", "--latest", str(runs), "--summary"]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0] == f"recording    {newest}"
    assert captured.err == f"vtrack review: the newest recording under {runs}: {newest}\n"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["review", "--latest", str(empty), "--summary"]) == 1
    assert capsys.readouterr().err == f"vtrack review: error: --latest: no .rrd recording under {empty}\n"
    assert main(["review", str(newest), "--latest", str(runs), "--summary"]) == 2
    assert capsys.readouterr().err == "vtrack review: error: give either RUN.rrd or --latest [DIR]\n"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_png_run_report_of_a_simulated_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A short lockstep run onto sand (truth and ground map recorded): the report is a large PNG."""
    pytest.importorskip("matplotlib", reason="--png needs the plot extra")
    path = tmp_path / "crawler1-20260101T000000Z.rrd"
    recorder = Recorder(path, vehicle_id="crawler1", strategy="predicted", batch_s=0.2)
    spec = RunSpec("demo", "predicted", 0, None, max_time=2.0)
    try:
        run_lockstep(spec, recorder=recorder)
    finally:
        recorder.close()
    out = tmp_path / "report" / "run.png"
    assert main(["review", str(path), "--png", str(out)]) == 0
    assert capsys.readouterr().out == f"{out}\n"
    width, height = _png_size(out)
    assert width >= 1600 and height >= 1000


def test_png_without_matplotlib_says_how_to_install_it(
    recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # what a missing package looks like to import
    assert main(["review", str(recording), "--png", str(tmp_path / "x.png")]) == 1
    assert capsys.readouterr().err == ("vtrack review: error: --png needs matplotlib, an optional extra: "
                                       "pip install 'vtrack[plot]'\n")
    assert not (tmp_path / "x.png").exists()


def test_review_module_loads_no_heavy_package() -> None:
    """`vtrack review`'s module is imported for every `vtrack` command: numpy, pyarrow, rerun and
    matplotlib only load when a review reads a recording."""
    code = ("import sys, station.review; "
            "print(sorted(m for m in ('numpy', 'pyarrow', 'rerun', 'matplotlib') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.stdout.strip() == "[]", done.stderr


@pytest.mark.parametrize("with_blueprint", [True, False])
def test_web_serves_rerun_viewer_on_localhost(tmp_path: Path, with_blueprint: bool) -> None:
    path = tmp_path / "run.rrd"
    write_schema_recording(path, blueprint=with_blueprint)
    web, grpc = free_tcp_port(), free_tcp_port()
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "station.main",
            "review",
            str(path),
            "--web",
            "--web-port",
            str(web),
            "--grpc-port",
            str(grpc),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
        # Ctrl-C must reach it even when this test runs with SIGINT ignored (a background job of a
        # non-interactive shell inherits SIG_IGN, and so would the child).
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.startswith(
            f"rerun web viewer of {path}: http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F"
            f"127.0.0.1%3A{grpc}%2Fproxy"
        )
        page, deadline = "", time.monotonic() + 30.0
        while time.monotonic() < deadline and "Rerun" not in page:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2.0) as response:
                    page = response.read().decode(errors="replace")
            except OSError:
                time.sleep(0.2)
        assert "Rerun" in page, "the web viewer did not come up"
        with socket.create_connection(("127.0.0.1", grpc), timeout=2.0):
            pass  # the recording's data server is up too
    finally:
        child.send_signal(signal.SIGINT)
        assert child.wait(timeout=20) == 0
    with pytest.raises(OSError):  # the viewer went with it
        socket.create_connection(("127.0.0.1", web), timeout=2.0).close()
