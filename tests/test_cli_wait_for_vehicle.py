"""`vtrack upload --wait-for-vehicle S`: connect once the vehicle is up, upload once it says it is ready.

A vehicle here is a real zenoh peer on 127.0.0.1 (as vtrack-bridge is by default) that publishes
telemetry at 20 Hz with the fields the command reads and answers uploads; it comes up after the command
started. tests/test_readme.py runs the same option against the real service and simulator.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from harness.testbench import free_tcp_port, zenoh_test_config
from station.main import main

VEHICLE = "crawler7"
LINE = "t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,0,0,0.2,0\n1.0,0.2,0,0,0.2,0\n"


class LateVehicle:
    """A zenoh peer listening on `endpoint` from `start()`, publishing `self.telemetry` every 50 ms."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.telemetry: dict[str, Any] = {"state": "IDLE", "ready": False,
                                          "estimator": {"converged": False, "stale": ["belts", "gyro"]}}
        self.uploads: list[tuple[float, bool]] = []  # (time, ready when it came)
        self._stop = threading.Event()
        self._session: zenoh.Session | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._session = zenoh.open(zenoh_test_config("peer", listen=[self.endpoint]))

        def on_upload(query: zenoh.Query) -> None:
            self.uploads.append((time.monotonic(), self.telemetry.get("ready") is True))
            query.reply(query.key_expr, json.dumps({"accepted": True, "id": "0001-late", "duration": 1.0}))

        self._session.declare_queryable(f"vtrack/{VEHICLE}/trajectory", on_upload)
        publisher = self._session.declare_publisher(f"vtrack/{VEHICLE}/telemetry")

        def publish() -> None:
            while not self._stop.wait(0.05):
                publisher.put(json.dumps({"t": time.monotonic(), **self.telemetry}))

        self._thread = threading.Thread(target=publish, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._session is not None:
            self._session.close()


@pytest.fixture
def vehicle() -> Iterator[LateVehicle]:
    late = LateVehicle(f"tcp/127.0.0.1:{free_tcp_port()}")
    yield late
    late.close()


@pytest.fixture
def line(tmp_path: Path) -> Path:
    path = tmp_path / "line.csv"
    path.write_text(LINE)
    return path


def upload_in_background(line: Path, endpoint: str, wait_s: float) -> tuple[threading.Thread, list[int]]:
    """main(["upload", ...]) on a thread (the command under test); its exit code lands in the list."""
    code: list[int] = []
    argv = ["upload", str(line), "--vehicle", VEHICLE, "--connect", endpoint, "--timeout", "1",
            "--wait-for-vehicle", str(wait_s)]
    thread = threading.Thread(target=lambda: code.append(main(argv)), daemon=True)
    thread.start()
    return thread, code


def test_it_connects_once_the_vehicle_is_up_and_uploads_once_it_is_ready(
    vehicle: LateVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    thread, code = upload_in_background(line, vehicle.endpoint, 60.0)
    time.sleep(1.5)  # nothing listens yet: the command keeps trying
    assert thread.is_alive() and not code, capsys.readouterr().err
    vehicle.start()
    time.sleep(1.0)  # up, but not ready: no upload yet
    assert vehicle.uploads == []
    vehicle.telemetry = {"state": "IDLE", "ready": True, "estimator": {"converged": True, "stale": []}}
    thread.join(60.0)
    assert code == [0], capsys.readouterr().err
    assert [ready for _t, ready in vehicle.uploads] == [True]
    assert capsys.readouterr().out.startswith(f"accepted by {VEHICLE}: trajectory 0001-late")


def test_a_vehicle_that_never_gets_ready_is_named_with_the_reason(
    vehicle: LateVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    vehicle.start()
    thread, code = upload_in_background(line, vehicle.endpoint, 2.0)
    thread.join(60.0)
    assert code == [3]
    err = capsys.readouterr().err
    assert err.startswith(f"vtrack upload: error: vehicle {VEHICLE} is not ready after ")
    assert err.count("\n") == 1
    assert "sensor(s) silent: belts, gyro" in err
    assert vehicle.uploads == []


def test_a_stopped_or_faulted_vehicle_is_refused_at_once(
    vehicle: LateVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    vehicle.telemetry = {"state": "FAULT", "reason": "e-stop pressed", "ready": False}
    vehicle.start()
    started = time.monotonic()
    thread, code = upload_in_background(line, vehicle.endpoint, 60.0)
    thread.join(60.0)
    assert code == [2]
    assert time.monotonic() - started < 30.0  # not the whole minute: waiting cannot help
    err = capsys.readouterr().err
    assert err == (f"vtrack upload: error: vehicle {VEHICLE} is FAULT (e-stop pressed); it takes no upload "
                   "until `vtrack reset`\n")
    assert vehicle.uploads == []


def test_no_vehicle_at_all_is_unreachable_after_the_wait(line: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    thread, code = upload_in_background(line, endpoint, 1.0)
    thread.join(60.0)
    assert code == [3]
    err = capsys.readouterr().err
    assert err.startswith(f"vtrack upload: error: cannot reach the zenoh router or vehicle at {endpoint} "
                          "within ")
    assert "check that vtrack-bridge" in err and err.count("\n") == 1
