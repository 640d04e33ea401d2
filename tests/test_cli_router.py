"""`vtrack router`: the ground station's zenoh hub as its own process, vehicles and commands through it."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from bridge.zenoh_api import ZenohApi
from harness.testbench import free_tcp_port, zenoh_test_config
from station.main import main

ROOT = Path(__file__).resolve().parents[1]



def start_router(*argv: str) -> subprocess.Popen[str]:
    """`vtrack router ...`, returned once it says where it listens."""
    child = subprocess.Popen(
        [sys.executable, "-m", "station.main", "router", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    line = child.stdout.readline()
    if not line:
        child.wait(timeout=10)
        raise AssertionError(f"vtrack router did not start: {child.stderr.read() if child.stderr else ''}")
    return child


def stop(child: subprocess.Popen[str]) -> tuple[int, str]:
    child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=20)
    return child.returncode, err


@pytest.fixture
def router() -> Iterator[tuple[str, subprocess.Popen[str]]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    child = start_router("--listen", endpoint)
    try:
        yield endpoint, child
    finally:
        if child.poll() is None:
            stop(child)


def client(endpoint: str) -> zenoh.Config:
    return zenoh_test_config("client", connect=[endpoint])


def test_vehicles_and_commands_meet_through_the_router(
    router: tuple[str, subprocess.Popen[str]], capsys: pytest.CaptureFixture[str]
) -> None:
    endpoint, child = router
    calls: list[bytes] = []

    def handler(kind: str, payload: bytes) -> dict[str, Any]:
        calls.append(payload)
        return {"accepted": True, "command": "stop", "state": "STOPPED"}

    vehicles = [
        ZenohApi(v, handler, config_factory=lambda: client(endpoint)) for v in ("crawler1", "crawler2")
    ]
    try:
        for api in vehicles:
            assert api.start(wait_s=10.0), api.last_error
            api.publish_status({"t": 0.0, "state": "IDLE", "reason": "started", "trajectory_id": None})
        assert main(["fleet", "--connect", endpoint]) == 0
        assert [line.split()[:2] for line in capsys.readouterr().out.splitlines()[1:]] == [
            ["crawler1", "IDLE"],
            ["crawler2", "IDLE"],
        ]
        assert main(["stop", "--vehicle", "crawler2", "--connect", endpoint]) == 0
        assert calls == [b'{"command": "stop"}']
    finally:
        for api in vehicles:
            api.close()
    code, err = stop(child)
    assert code == 0 and err.strip() == "vtrack router stopped"


def test_it_says_where_it_listens() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    child = subprocess.Popen(
        [sys.executable, "-m", "station.main", "router", "--listen", endpoint],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    first = child.stdout.readline()
    assert first.startswith("vtrack router ") and first.endswith(
        f" listening on {endpoint}; Ctrl-C to stop\n"
    )
    assert stop(child)[0] == 0


def test_a_taken_port_is_a_one_line_error(
    router: tuple[str, subprocess.Popen[str]], capsys: pytest.CaptureFixture[str]
) -> None:
    endpoint, _ = router
    assert main(["router", "--listen", endpoint]) == 1
    err = capsys.readouterr().err
    assert err.startswith("vtrack router: error: cannot start the zenoh router: ") and err.count("\n") == 1
    assert "Address already in use" in err


def test_a_configuration_must_be_in_router_mode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "client.json5"
    config.write_text('{ mode: "client" }')
    assert main(["router", "--zenoh-config", str(config)]) == 1
    assert capsys.readouterr().err == (
        f"vtrack router: error: zenoh configuration '{config}' has mode "
        "'client'; vtrack router needs \"router\"\n"
    )
    assert main(["router", "--zenoh-config", str(tmp_path / "absent.json5")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["router", "--listen", "bogus"]) == 1
    assert capsys.readouterr().err == (
        "vtrack router: error: bad --listen endpoint ['bogus']: Endpoints must be "
        "of the form <protocol>/<address>[?<metadata>][#<config>]: bogus\n")
