"""The `vtrack` commands against vehicles over real zenoh sessions on 127.0.0.1.

Two vehicles (crawler1, crawler2) join a zenoh router as clients, each through the bridge's real zenoh
interface (bridge.zenoh_api.ZenohApi); behind it, a scripted vehicle answers uploads and commands and
publishes telemetry at 20 Hz, playing a short run after an accepted upload. The commands run in this
process through station.main.main and connect to the router like a ground station.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from bridge.zenoh_api import ZenohApi
from harness.testbench import free_tcp_port, zenoh_test_config
from station.main import main

ROOT = Path(__file__).resolve().parents[1]
LINE = "t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,0,0,0.2,0\n1.0,0.2,0,0,0.2,0\n"
ERRORS = [(0.01, 0.0), (0.0, -0.02), (0.03, 0.04), (-0.01, 0.01)]





class ScriptedVehicle:
    """A vehicle behind the bridge's zenoh interface: replies as told, plays a run after an upload."""

    def __init__(self, vehicle_id: str, endpoint: str) -> None:
        self.vehicle_id = vehicle_id
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.upload_reply: dict[str, Any] = {"accepted": True, "id": "0001-abcd", "duration": 0.5}
        self.end_state = "FINISHED"
        self.state, self.trajectory_id, self.reason = "IDLE", None, "started"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.api = ZenohApi(
            vehicle_id, self._handle, config_factory=lambda: zenoh_test_config("client", connect=[endpoint])
        )

    def start(self, *, announce: bool = True) -> None:
        assert self.api.start(wait_s=10.0), self.api.last_error
        if announce:
            self.set_state("IDLE", None, "started")
        self._spawn(self._tick, name="ticker")

    def close(self) -> None:
        self._stop.set()
        self.settle()
        self.api.close()

    def settle(self) -> None:
        """Wait for the runs played so far (and, once closing, the telemetry ticker) to end."""
        for thread in list(self._threads):
            if thread.name != "ticker" or self._stop.is_set():
                thread.join()

    def _spawn(self, target: Any, *args: Any, name: str = "run") -> None:
        thread = threading.Thread(target=target, args=args, daemon=True, name=name)
        self._threads.append(thread)
        thread.start()

    def set_state(self, state: str, trajectory_id: str | None, reason: str) -> None:
        with self._lock:
            self.state, self.trajectory_id, self.reason = state, trajectory_id, reason
            self.api.publish_status(
                {
                    "t": time.monotonic(),
                    "state": state,
                    "previous": "?",
                    "reason": reason,
                    "trajectory_id": trajectory_id,
                }
            )

    def telemetry(self, progress: float = 0.0, error: tuple[float, float] | None = None) -> dict[str, Any]:
        return {
            "t": time.monotonic(),
            "state": self.state,
            "reason": self.reason,
            "trajectory_id": self.trajectory_id,
            "progress": progress,
            "x": 1.5,
            "y": -0.25,
            "theta": 0.5,
            "v_ox": 0.2,
            "v_oy": 0.0,
            "omega": 0.1,
            "virtual": {"measured": None, "predicted": {"x": 0.02, "y": 0.0, "tread": 0.4}},
            "error": None if error is None else {"x": error[0], "y": error[1], "theta": 0.0},
            "cmd": {"left": 0.19, "right": 0.21, "mode": "DRIVE"},
            "belt": {"left": 0.18, "right": 0.2},
            "loop": {"period_jitter_ms_p99": 0.3, "latency_ms": 2.0, "overruns": 0},
        }

    def _tick(self) -> None:
        while not self._stop.wait(0.05):
            with self._lock:
                self.api.publish_telemetry(self.telemetry())

    def _play(self, trajectory_id: str) -> None:
        self.set_state("TRACKING", trajectory_id, f"trajectory {trajectory_id} accepted")
        for k, error in enumerate(ERRORS):
            with self._lock:
                self.api.publish_telemetry(self.telemetry(k / len(ERRORS), error))
            time.sleep(0.01)
        self.set_state(
            self.end_state, trajectory_id, "end reached" if self.end_state == "FINISHED" else "belts silent"
        )

    def _handle(self, kind: str, payload: bytes) -> dict[str, Any]:
        request = json.loads(payload)
        self.calls.append((kind, request))
        if kind == "trajectory":
            reply = dict(self.upload_reply)
            if reply["accepted"]:
                self._spawn(self._play, reply["id"])
            return reply
        if request["command"] == "reset" and self.state == "TRACKING":
            return {"accepted": False, "error": "reset while TRACKING: send stop first"}
        state = "IDLE" if request["command"] == "reset" else "STOPPED"
        self.set_state(
            state, None if state == "IDLE" else self.trajectory_id, f"{request['command']} command"
        )
        return {"accepted": True, "command": request["command"], "state": state}


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(zenoh_test_config("router", listen=[endpoint]))
    yield endpoint
    session.close()


@pytest.fixture(scope="module")
def vehicles(router: str) -> Iterator[dict[str, ScriptedVehicle]]:
    fleet = {v: ScriptedVehicle(v, router) for v in ("crawler1", "crawler2")}
    try:
        for vehicle in fleet.values():
            vehicle.start()
        yield fleet
    finally:
        for vehicle in fleet.values():
            vehicle.close()


@pytest.fixture
def crawler1(vehicles: dict[str, ScriptedVehicle]) -> Iterator[ScriptedVehicle]:
    vehicle = vehicles["crawler1"]
    vehicle.calls.clear()
    yield vehicle
    vehicle.settle()
    vehicle.upload_reply = {"accepted": True, "id": "0001-abcd", "duration": 0.5}
    vehicle.end_state = "FINISHED"
    vehicle.set_state("IDLE", None, "started")


@pytest.fixture
def line(tmp_path: Path) -> Path:
    path = tmp_path / "line.csv"
    path.write_text(LINE)
    return path


def vtrack(router: str, *argv: str) -> int:
    return main([*argv, "--connect", router, "--timeout", "3"])


def test_upload_sends_the_csv_as_samples_and_prints_the_reply(
    router: str, crawler1: ScriptedVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert vtrack(router, "upload", str(line)) == 0
    assert capsys.readouterr().out == "accepted by crawler1: trajectory 0001-abcd, 0.50 s, 3 samples\n"
    [(kind, request)] = crawler1.calls
    assert kind == "trajectory" and request["samples"]["x"] == [0.0, 0.1, 0.2]


def test_upload_wait_follows_the_run_to_finished_and_prints_its_rms(
    router: str, crawler1: ScriptedVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert vtrack(router, "upload", str(line), "--wait") == 0
    rms = math.sqrt(sum(x * x + y * y for x, y in ERRORS) / len(ERRORS))
    last = capsys.readouterr().out.splitlines()[-1]
    assert last == (
        f"FINISHED: trajectory 0001-abcd (end reached); RMS position error {100 * rms:.2f} cm, "
        f"max 5.00 cm over {len(ERRORS)} telemetry samples (the vehicle's estimate)"
    )


def test_upload_wait_reports_a_fault_with_exit_4(
    router: str, crawler1: ScriptedVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    crawler1.end_state = "FAULT"
    assert vtrack(router, "upload", str(line), "--wait") == 4
    assert capsys.readouterr().out.splitlines()[-1].startswith("FAULT: trajectory 0001-abcd (belts silent)")


def test_a_refusal_by_the_vehicle_is_printed_with_exit_2(
    router: str, crawler1: ScriptedVehicle, line: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    crawler1.upload_reply = {
        "accepted": False,
        "error": "the vehicle is STOPPED (stop command); send a reset",
    }
    assert vtrack(router, "upload", str(line)) == 2
    assert capsys.readouterr().err == (
        "vtrack upload: error: refused by crawler1: the vehicle is STOPPED (stop command); send a reset\n"
    )


def test_stop_estop_reset_reach_only_the_named_vehicle(
    router: str,
    vehicles: dict[str, ScriptedVehicle],
    crawler1: ScriptedVehicle,
    capsys: pytest.CaptureFixture[str],
) -> None:
    vehicles["crawler2"].calls.clear()
    for command in ("stop", "estop", "reset"):
        assert vtrack(router, command) == 0
    assert [r["command"] for _, r in crawler1.calls] == ["stop", "estop", "reset"]
    assert vehicles["crawler2"].calls == []
    assert capsys.readouterr().out.splitlines() == [
        "crawler1: stop accepted, state STOPPED",
        "crawler1: estop accepted, state STOPPED",
        "crawler1: reset accepted, state IDLE",
    ]


def test_a_refused_command_exits_2(
    router: str, crawler1: ScriptedVehicle, capsys: pytest.CaptureFixture[str]
) -> None:
    crawler1.set_state("TRACKING", "0001-abcd", "trajectory 0001-abcd accepted")
    assert vtrack(router, "reset") == 2
    assert capsys.readouterr().err == (
        "vtrack reset: error: reset refused by crawler1: reset while TRACKING: send stop first\n"
    )


def test_status_and_fleet(
    router: str,
    vehicles: dict[str, ScriptedVehicle],
    crawler1: ScriptedVehicle,
    capsys: pytest.CaptureFixture[str],
) -> None:
    vehicles["crawler2"].set_state("STOPPED", "0007-beef", "estop command")
    assert vtrack(router, "status", "--vehicle", "crawler2") == 0
    assert capsys.readouterr().out.startswith("crawler2: STOPPED trajectory 0007-beef (estop command) at t=")
    assert vtrack(router, "fleet") == 0
    assert capsys.readouterr().out.splitlines() == [
        "VEHICLE   STATE    TRAJECTORY  REASON",
        "crawler1  IDLE     -           started",
        "crawler2  STOPPED  0007-beef   estop command",
    ]
    assert vtrack(router, "fleet", "--json") == 0
    fleet = json.loads(capsys.readouterr().out)
    assert sorted(fleet) == ["crawler1", "crawler2"] and fleet["crawler2"]["state"] == "STOPPED"
    vehicles["crawler2"].set_state("IDLE", None, "reset command")


def test_watch_count_prints_that_many_samples_of_that_vehicle_only(
    router: str, vehicles: dict[str, ScriptedVehicle], capsys: pytest.CaptureFixture[str]
) -> None:
    assert vtrack(router, "watch", "--vehicle", "crawler2", "--count", "3") == 0
    blocks = capsys.readouterr().out.strip("\n").split("\n\n")
    assert len(blocks) == 3
    for block in blocks:
        lines = block.splitlines()
        assert lines[0].startswith("crawler2  IDLE  trajectory -  progress   0.0 %")
        assert lines[1] == "pose      x +1.500 m  y -0.250 m  theta +28.6 deg"
        assert "virtual   measured  x - m  y - m  tread - m" in lines
        assert "belts     cmd L +0.190 R +0.210 m/s DRIVE  speed L +0.180 R +0.200 m/s" in lines


def test_before_its_first_state_change_a_vehicles_state_comes_from_its_telemetry(
    router: str, vehicles: dict[str, ScriptedVehicle], capsys: pytest.CaptureFixture[str]
) -> None:
    quiet = ScriptedVehicle("crawler7", router)
    quiet.start(announce=False)  # its status queryable answers {"state": "UNKNOWN"}
    try:
        assert vtrack(router, "status", "--vehicle", "crawler7") == 0
        assert capsys.readouterr().out.startswith("crawler7: IDLE (started) at t=")
        assert vtrack(router, "fleet") == 0
        assert "crawler7  IDLE" in capsys.readouterr().out
    finally:
        quiet.close()


@pytest.mark.parametrize(
    "argv",
    [
        ["upload", "LINE", "--vehicle", "crawler9"],
        ["stop", "--vehicle", "crawler9"],
        ["status", "--vehicle", "crawler9"],
        ["watch", "--once", "--vehicle", "crawler9"],
    ],
)
def test_an_unknown_vehicle_is_named_with_the_live_ones(
    router: str,
    vehicles: dict[str, ScriptedVehicle],
    line: Path,
    argv: list[str],
    capsys: pytest.CaptureFixture[str],
) -> None:
    started = time.monotonic()
    assert (
        main([str(line) if a == "LINE" else a for a in argv] + ["--connect", router, "--timeout", "1"]) == 3
    )
    assert capsys.readouterr().err == (
        f"vtrack {argv[0]}: error: no vehicle 'crawler9' on the zenoh network "
        "(live vehicles: crawler1, crawler2)\n"
    )
    assert time.monotonic() - started < 10.0  # the 1 s --timeout, not a hang (margin for slow machines)


@pytest.mark.parametrize(
    "command", [["upload", "LINE"], ["status"], ["stop"], ["watch", "--once"], ["fleet"]]
)
def test_an_unreachable_router_is_one_line_and_exit_3(
    line: Path, command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert main([str(line) if a == "LINE" else a for a in command] + ["--connect", endpoint]) == 3
    err = capsys.readouterr().err
    assert err == (
        f"vtrack {command[0]}: error: cannot reach the zenoh router or vehicle at {endpoint} within 2 s: "
        "check that vtrack-bridge (or, for a fleet, vtrack router) runs there, or give its endpoint with "
        "--connect or a --zenoh-config file\n"
    )


@contextlib.contextmanager
def unanswering_endpoint(kind: str) -> Iterator[str]:
    """A loopback endpoint that never answers zenoh: "silent" accepts TCP (the kernel's backlog) and
    never speaks; "dropped" has a full accept queue, so the kernel drops the SYNs (as a host that is
    off the network would)."""
    with socket.socket() as listener, contextlib.ExitStack() as fillers:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8 if kind == "silent" else 0)
        port = listener.getsockname()[1]
        if kind == "dropped":
            for _ in range(3):
                filler = fillers.enter_context(socket.socket())
                filler.setblocking(False)
                with contextlib.suppress(BlockingIOError):
                    filler.connect(("127.0.0.1", port))
        yield f"tcp/127.0.0.1:{port}"


@pytest.mark.parametrize("kind", ["silent", "dropped"])
@pytest.mark.parametrize("command", [["upload", "LINE"], ["status"], ["fleet"]])
def test_an_endpoint_that_never_answers_is_unreachable_within_the_timeout(
    line: Path, command: list[str], kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [str(line) if a == "LINE" else a for a in command]
    with unanswering_endpoint(kind) as endpoint:
        started = time.monotonic()
        assert main([*argv, "--connect", endpoint, "--timeout", "0.5"]) == 3
        elapsed = time.monotonic() - started
    err = capsys.readouterr().err
    assert err.startswith(f"vtrack {command[0]}: error: cannot reach the zenoh router or vehicle at "
                          f"{endpoint} within 0.5 s: check that vtrack-bridge") and err.count("\n") == 1, err
    assert elapsed < 8.0, f"took {elapsed:.1f} s; zenoh's own open timeout is 10 s"


def test_bad_options_and_configurations_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["status", "--vehicle", "crawler/1"]) == 1
    assert capsys.readouterr().err == (
        "vtrack status: error: bad vehicle id 'crawler/1': use letters, digits, '-' and '_' only\n"
    )
    assert main(["status", "--zenoh-config", str(tmp_path / "absent.json5")]) == 1
    assert "does not exist" in capsys.readouterr().err
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: 'client', connect: { endpoints: [ }")
    assert main(["status", "--zenoh-config", str(broken)]) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith(f"vtrack status: error: zenoh configuration '{broken}' is invalid")
        and err.count("\n") == 1
    )


@pytest.mark.skipif(
    shutil.which("tmux") is None, reason="tmux is not installed: the in-place redraw is not checked"
)
def test_watch_redraws_in_place_on_a_terminal(
    router: str, vehicles: dict[str, ScriptedVehicle], tmp_path: Path
) -> None:
    session = f"vtrack-watch-{free_tcp_port()}"
    command = f"{sys.executable} -m station.main watch --vehicle crawler1 --connect {router} --rate 20"
    subprocess.run(
        ["tmux", "new-session", "-d", "-s", session, "-x", "120", "-y", "30", "-c", str(ROOT), command],
        check=True,
    )
    try:
        screen = ""
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            time.sleep(0.2)
            screen = subprocess.run(
                ["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True, check=True
            ).stdout
            if screen.count("pose      x") and "loop      jitter" in screen:
                break
        time.sleep(1.0)  # twenty redraws later...
        screen = subprocess.run(
            ["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True, check=True
        ).stdout
        assert screen.count("crawler1  IDLE") == 1, screen  # ...still one block, drawn over itself
        assert screen.splitlines()[0].startswith("crawler1  IDLE  trajectory -"), screen
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], check=False)
