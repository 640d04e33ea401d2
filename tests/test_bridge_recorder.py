"""The bridge's rerun recording, written by the real recorder and read back with rerun's own RrdReader."""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from bridge.recorder import Recorder, recording_path
from recording.records import CycleRecord, DesiredPath, Event, GroundRegion

ROOT = Path(__file__).resolve().parents[1]


def _record(t: float, *, tracking: bool = True) -> CycleRecord:
    return CycleRecord(
        t=t, state=1 if tracking else 0, x=0.3 * t, y=0.1 * t, theta=0.2 * t,
        v_ox=0.3, v_oy=-0.01, omega=0.2, belt_left=0.28, belt_right=0.32,
        cmd_left=0.27, cmd_right=0.33, mode=1, saturated=False,
        predicted=(0.02, -0.01, 0.4), virtual_centre=(0.3 * t + 0.02, 0.1 * t),
        measured=(0.021, -0.011, 0.41) if tracking else None,
        sphere=(0.05, -0.02) if tracking else None,
        desired=(0.3 * t, 0.1 * t + 0.01, 0.2 * t) if tracking else None,
        error=(0.003, 0.004, 0.01) if tracking else None,
        period_ms=10.0, latency_ms=2.5,
    )


def _columns(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> {column name -> concatenated values} over the recording's chunks (log_time dropped)."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            columns.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def test_recording_path_is_vehicle_id_and_utc_stamp(tmp_path: Path) -> None:
    when = datetime(2026, 3, 4, 5, 6, 7, tzinfo=UTC)
    assert recording_path(tmp_path, "crawler7", when) == tmp_path / "crawler7-20260304T050607Z.rrd"


def test_schema_entities_timeline_units_properties_and_blueprint(tmp_path: Path) -> None:
    path = tmp_path / "crawler1-20260101T000000Z.rrd"
    recorder = Recorder(path, vehicle_id="crawler1", strategy="predicted", batch_s=0.05)
    recorder.record(_record(0.0, tracking=False))
    recorder.desired_path(DesiredPath(0.01, "0001-abcd", np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]])))
    recorder.ground_map("concrete", [GroundRegion("sand east", "dry_sand",
                                                  ((0.3, -50.0), (50.0, -50.0), (50.0, 50.0), (0.3, 50.0)))])
    recorder.event(Event(0.01, "INFO", "IDLE -> TRACKING: trajectory 0001-abcd accepted", "state"))
    times = [0.01 * k for k in range(1, 201)]
    for t in times:
        recorder.record(_record(t))
    recorder.event(Event(2.0, "ERROR", "FAULT: belts silent for 0.06 s", "fault"))
    recorder.close()
    assert recorder.failed is None and recorder.dropped == 0

    reader = RrdReader(path)
    assert [r.application_id for r in reader.recordings()] == ["vtrack"]
    # The layout at the start, again once the path is known (the map's eye above it) and at the end (the
    # error axis fitted): the viewer opens on the last default one.
    assert len(reader.blueprints()) == 3, "the blueprint is saved with the recording"
    assert len(reader.stream(store=reader.blueprints()[-1]).to_chunks()) > 0

    cols = _columns(path)
    expected = [
        "/world/path/desired", "/world/path/estimate", "/world/path/virtual_centre",
        "/world/vehicle", "/world/vehicle/outline", "/world/vehicle/heading", "/world/vehicle/o_prime",
        "/world/ground/0", "/world/ground/1", "/world/legend/estimate",
        "/error/x_cm", "/error/y_cm", "/error/heading_deg", "/error/position_cm",
        "/virtual/measured/x_cm", "/virtual/measured/y_cm", "/virtual/measured/tread_cm",
        "/virtual/predicted/x_cm", "/virtual/predicted/y_cm", "/virtual/predicted/tread_cm",
        "/sphere/beta", "/sphere/gamma",
        "/belt/cmd/left", "/belt/cmd/right", "/belt/speed/left", "/belt/speed/right",
        "/pose/x", "/pose/y", "/pose/theta", "/velocity/v_ox", "/velocity/v_oy", "/velocity/omega",
        "/state", "/state/name", "/events", "/loop/period_ms", "/loop/latency_ms",
    ]
    missing = [e for e in expected if e not in cols]
    assert not missing, f"entities missing from the recording: {missing}"

    # Every cycle is on the vehicle_time timeline, in order, with its value.
    pose_x = cols["/pose/x"]
    t_read = [td.total_seconds() for td in pose_x["vehicle_time"]]
    assert t_read == pytest.approx([0.0, *times], abs=1e-6)
    assert [v[0] for v in pose_x["Scalars:scalars"]] == pytest.approx([0.3 * t for t in [0.0, *times]])
    # Errors exist only while tracking (the first record was idle), in cm and deg; position = norm of (x, y).
    assert len(cols["/error/position_cm"]["Scalars:scalars"]) == len(times)
    assert cols["/error/position_cm"]["Scalars:scalars"][0][0] == pytest.approx(0.5)
    assert cols["/error/x_cm"]["Scalars:scalars"][0][0] == pytest.approx(0.3)
    assert cols["/error/heading_deg"]["Scalars:scalars"][0][0] == pytest.approx(np.degrees(0.01))
    assert cols["/virtual/predicted/tread_cm"]["Scalars:scalars"][0][0] == pytest.approx(40.0)
    # Each plotted series has its name and colour (static SeriesLines).
    assert cols["/error/heading_deg"]["SeriesLines:names"] == [["heading"]]
    # The states by name, at their changes only.
    assert cols["/state/name"]["StateChange:state"] == [["IDLE"], ["TRACKING"]]
    # The estimate's path: one segment per cycle, each from the cycle before (across batches too).
    segments = [np.asarray(s[0]) for s in cols["/world/path/estimate"]["LineStrips3D:strips"]]
    assert len(segments) == len(times) + 1
    for before, after in itertools.pairwise(segments):
        assert after[0] == pytest.approx(before[1])
    # The vehicle's pose at each cycle is the transform of its outline.
    assert cols["/world/vehicle"]["Transform3D:translation"][-1][0][:2] == pytest.approx([0.6, 0.2], abs=1e-6)
    # The desired path is one line strip of the accepted trajectory.
    strips = cols["/world/path/desired"]["LineStrips3D:strips"]
    assert len(strips) == 1 and np.asarray(strips[0][0]).shape == (3, 3)
    # The ground under the path: concrete, then the sand region clipped to the map's extent.
    assert cols["/world/ground/1/name"]["Points3D:labels"] == [["dry_sand"]]
    sand = np.asarray(cols["/world/ground/1"]["Mesh3D:vertex_positions"][-1])
    assert sand[:, 0].min() == pytest.approx(0.3) and sand[:, 0].max() < 3.0
    # A fault is an ERROR TextLog whose text starts with FAULT.
    events = cols["/events"]
    faults = [text for text, level in zip(events["TextLog:text"], events["TextLog:level"], strict=True)
              if level == ["ERROR"]]
    assert faults == [["FAULT: belts silent for 0.06 s"]]
    props = cols["/__properties/vtrack"]
    assert props["vehicle_id"][-1] == ["crawler1"] and props["strategy"][-1] == ["predicted"]
    assert props["trajectory_ids"][-1] == ["0001-abcd"]


def test_headings_are_unwrapped_across_batches(tmp_path: Path) -> None:
    """The estimate turns 1.5 laps: its theta in the file climbs without a jump at +-pi."""
    path = tmp_path / "turning.rrd"
    recorder = Recorder(path, vehicle_id="crawler1", strategy="predicted", batch_s=0.02)
    turned = np.linspace(0.0, 3.0 * np.pi, 300)
    for k, angle in enumerate(turned):
        record = _record(k / 64)  # (times exact in nanoseconds)
        recorder.record(dataclasses.replace(record, theta=float(np.angle(np.exp(1j * angle)))))
        if k % 50 == 0:
            time.sleep(0.03)  # several batches
    recorder.close()
    theta = [v[0] for v in _columns(path)["/pose/theta"]["Scalars:scalars"]]
    assert theta == pytest.approx(turned, abs=1e-9)


def test_unwritable_file_warns_and_drops_instead_of_raising(caplog: pytest.LogCaptureFixture) -> None:
    recorder = Recorder("/dev/full", vehicle_id="crawler1", strategy="naive", batch_s=0.05)
    for k in range(10):
        recorder.record(_record(0.01 * k))
    recorder.close()
    assert recorder.failed is not None and not recorder.active
    assert any("recording stopped" in r.message for r in caplog.records)


def test_disk_filling_mid_run_stops_recording_and_the_caller_goes_on(tmp_path: Path) -> None:
    """A file-size limit (RLIMIT_FSIZE) makes the file sink fail mid-run as a full disk does."""
    script = textwrap.dedent(
        f"""
        import os, resource, signal, sys
        sys.path.insert(0, {str(ROOT)!r})
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        from test_bridge_recorder import _record
        from bridge.recorder import Recorder
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))  # past the blueprint (150 kB)
        recorder = Recorder({str(tmp_path / "full.rrd")!r}, vehicle_id="c", strategy="naive", batch_s=0.02)
        cycles = 0
        for k in range(20000):
            recorder.record(_record(0.01 * k))
            cycles += 1
        recorder.close()
        print("cycles", cycles, "failed", recorder.failed is not None, flush=True)
        os._exit(0)  # as vtrack-bridge does after a failed recording: rerun's exit handlers may hang then
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "cycles 20000 failed True" in done.stdout
    assert "recording stopped (control goes on)" in done.stderr
