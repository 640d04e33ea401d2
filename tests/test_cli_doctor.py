"""`vtrack doctor` as a process on a real udp_multicast bus: against vtrack-sim, a silent bus, no bus."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from harness.testbench import ROOT, Bench, free_udp_port, udp_can_env


def doctor(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "station.main", "doctor", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def bus_env() -> dict[str, str]:
    return {**os.environ, **udp_can_env(free_udp_port()), "PYTHONPATH": str(ROOT)}


def test_doctor_passes_the_simulated_crawler_beside_the_running_service(tmp_path: Path) -> None:
    with Bench(tmp_path).start() as bench:
        bench.wait_ready(60.0)
        result = doctor("--duration", "3", "--json", str(tmp_path / "doctor.json"), env=bench.env)
        after = bench.wait_ready(10.0)  # the service went on undisturbed: the doctor only listens
    report = json.loads((tmp_path / "doctor.json").read_text())
    assert result.returncode == 0, result.stdout + result.stderr
    assert report["problems"] == [] and "OK: the crawler speaks the contract" in result.stdout
    gyro = report["messages"]["ImuGyro"]
    assert gyro["expected_hz"] == 200.0 and abs(gyro["rate_hz"] - 200.0) < 40.0
    assert report["messages"]["MotorCommand"]["count"] > 100  # the service's, seen as well
    assert report["crawler"]["state"] == "READY" and after["state"] == "IDLE"


def test_doctor_on_a_silent_bus_says_so_and_exits_1() -> None:
    result = doctor("--duration", "1", env=bus_env())
    assert result.returncode == 1
    assert result.stderr.strip() == "vtrack doctor: no frames from the crawler in 1 s"
    assert "Traceback" not in result.stderr


def test_doctor_without_a_bus_exits_3_in_one_line() -> None:
    env = {**os.environ, "CAN_INTERFACE": "no_such_interface", "PYTHONPATH": str(ROOT)}
    result = doctor("--duration", "1", env=env)
    assert result.returncode == 3
    assert result.stderr.startswith("vtrack doctor: error: cannot open the CAN bus")
    assert len(result.stderr.strip().splitlines()) == 1
