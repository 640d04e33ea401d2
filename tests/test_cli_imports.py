"""The ground station answers at once: `vtrack --help` and the networked commands import no heavy module.

A structural check, not a timing one (tools/bench_cli.py measures the time against `import zenoh, can`):
each case runs in a fresh interpreter and lists the heavy top-level packages in sys.modules afterwards.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness.testbench import ROOT, free_tcp_port

HEAVY = ("scipy", "filterpy", "numba", "rerun", "matplotlib", "mcap", "mcap_ros2", "rosbags")

PROBE = """
import contextlib, io, json, sys
from station.main import build_parser, main
build_parser()
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        main(json.loads(sys.argv[1]))
    except SystemExit:
        pass
heavy = set(json.loads(sys.argv[2]))
print(json.dumps(sorted({name.split(".")[0] for name in sys.modules} & heavy)))
"""


def heavy_modules_after(argv: list[str]) -> list[str]:
    """The heavy packages imported by building the parser and running `vtrack ARGV` in a new process."""
    done = subprocess.run([sys.executable, "-c", PROBE, json.dumps(argv), json.dumps(HEAVY)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=True)
    return json.loads(done.stdout)


@pytest.mark.parametrize("argv", [
    ["--help"],
    ["upload", "--help"],
    ["review", "--help"],
    ["demo", "--help"],
    ["bench", "--help"],
])
def test_help_imports_no_heavy_module(argv: list[str]) -> None:
    assert heavy_modules_after(argv) == []


@pytest.mark.parametrize("command", [["status"], ["fleet"], ["stop"], ["watch", "--once"]])
def test_the_networked_commands_import_no_heavy_module(command: list[str]) -> None:
    unreachable = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert heavy_modules_after([*command, "--connect", unreachable]) == []


def test_upload_to_an_unreachable_vehicle_says_so_before_its_local_check_imports_the_estimator(
        tmp_path: Path) -> None:
    """The session is opened first: without a vehicle the operator learns it without the second of
    imports the vehicle service's own validation costs (a malformed file is still refused first)."""
    line = tmp_path / "line.csv"
    line.write_text("t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n1,0.2,0,0,0.2,0\n")
    unreachable = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert heavy_modules_after(["upload", str(line), "--connect", unreachable]) == []


def test_the_recording_reader_needs_neither_rerun_at_import_nor_the_services_packages() -> None:
    """It shares the recording's names with the service through recording.layout only (floor 2), never
    through the service's package."""
    probe = ("import json, sys, station.recording; "
             "print(json.dumps(sorted({name.split('.')[0] for name in sys.modules})))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=True)
    assert set(json.loads(done.stdout)) & {*HEAVY, "can", "zenoh", "cantools", "sim", "bridge"} == set()


def test_the_vehicle_service_runs_without_the_simulators_package() -> None:
    """The service's modules (the recorder included) import nothing from sim/: a vehicle computer has only
    bridge/, recording/, vtrack/ and firmware_protocol/ (lint-imports keeps it statically: pyproject's
    service-without-sim contract; this checks what a run really loads)."""
    probe = ("import json, sys, bridge.cli, bridge.service, bridge.recorder; "
             "print(json.dumps(sorted({name.split('.')[0] for name in sys.modules})))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=True)
    assert "sim" not in json.loads(done.stdout)
