"""A fleet of three simulated crawlers behind one ground-station router, driven with the `vtrack` CLI.

Processes, as deployed: `vtrack router` (the hub), and per vehicle a `vtrack-sim` and a `vtrack-bridge`
on their own udp_multicast CAN bus (a distinct port each), the bridge a zenoh client of the router with
its vehicle id. The ground station uploads a different straight line to each with `vtrack upload
--wait`, all at once, and watches every vehicle's telemetry: each must finish, its telemetry must
reach the ground station, and nothing may cross between vehicles (no vehicle reports another's
trajectory, and each simulated crawler ends where its own line ends).
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import signal
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from harness.testbench import TOLERANT_SENSORS_TOML, free_tcp_port, free_udp_port, realtime_process
from station.ground import Ground, client_config
from station.main import main
from vtrack.paths import line
from vtrack.payload import trajectory_to_payload

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"  # interface-local IPv6 multicast: never leaves the host
VEHICLES = {"crawler1": 0.5, "crawler2": 0.6, "crawler3": 0.7}  # vehicle id -> length of its line (m)
SPEED = 0.2  # m/s


def python(*argv: str, env: dict[str, str] | None = None, log: Path | None = None) -> subprocess.Popen[str]:
    out = log.open("w") if log else subprocess.DEVNULL
    return subprocess.Popen(
        [sys.executable, *argv], cwd=ROOT, env=env, text=True, stdout=out, stderr=subprocess.STDOUT
    )


def terminate(child: subprocess.Popen[str]) -> int:
    """SIGTERM, and its exit code; a child that has not stopped 20 s later gets SIGABRT, so that its log
    holds the traceback of every thread (PYTHONFAULTHANDLER) where it hung, then SIGKILL."""
    if child.poll() is None:
        child.send_signal(signal.SIGTERM)
    try:
        return child.wait(timeout=20)
    except subprocess.TimeoutExpired:
        child.send_signal(signal.SIGABRT)
    try:
        return child.wait(timeout=10)
    except subprocess.TimeoutExpired:
        child.kill()
        return child.wait()


class Fleet:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.bridges: dict[str, subprocess.Popen[str]] = {}
        self.sims: dict[str, subprocess.Popen[str]] = {}
        self.router: subprocess.Popen[str] | None = None

    def start(self) -> None:
        self.router = subprocess.Popen(
            [sys.executable, "-m", "station.main", "router", "--listen", self.endpoint],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert self.router.stdout is not None and "listening on" in self.router.stdout.readline()
        zenoh_config = self.tmp / "vehicle-zenoh.json5"
        zenoh_config.write_text(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [self.endpoint]},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
        for vehicle in VEHICLES:
            env = dict(
                os.environ,
                PYTHONFAULTHANDLER="1",
                CAN_INTERFACE="udp_multicast",
                CAN_CHANNEL=GROUP,
                CAN_CONFIG=json.dumps({"hop_limit": 0, "port": free_udp_port()}),
            )
            self.sims[vehicle] = python(
                "-m",
                "sim.cli",
                "--truth",
                str(self.tmp / f"{vehicle}-truth.csv"),
                "--log-level",
                "WARNING",
                env=env,
                log=self.tmp / f"{vehicle}-sim.log",
            )
            bridge_config = self.tmp / f"{vehicle}-bridge.toml"
            bridge_config.write_text(TOLERANT_SENSORS_TOML)
            self.bridges[vehicle] = python(
                "-m",
                "bridge",
                "--config",
                str(bridge_config),
                "--vehicle-id",
                vehicle,
                "--zenoh-config",
                str(zenoh_config),
                "--log-dir",
                str(self.tmp / vehicle),
                "--log-level",
                "WARNING",
                env=env,
                log=self.tmp / f"{vehicle}-bridge.log",
            )

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-6000:]}" for p in sorted(self.tmp.glob("*.log")))

    def stop(self) -> dict[str, int]:
        codes = {f"bridge {v}": terminate(c) for v, c in self.bridges.items()}  # bridges first: they brake
        codes.update({f"sim {v}": terminate(c) for v, c in self.sims.items()})
        if self.router is not None:
            codes["router"] = terminate(self.router)
        return codes


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    fleet = Fleet(tmp_path)
    try:
        fleet.start()
        yield fleet
    finally:
        fleet.stop()


def wait_until_ready(fleet: Fleet, inbox: queue.SimpleQueue[tuple[str, bytes]], timeout: float) -> None:
    """Until every vehicle's telemetry says its estimator has converged."""
    ready: set[str] = set()
    deadline = time.monotonic() + timeout
    while ready != set(VEHICLES):
        remaining = deadline - time.monotonic()
        try:
            key, payload = inbox.get(timeout=max(remaining, 0.01))
        except queue.Empty:
            pytest.fail(f"vehicles not ready after {timeout:.0f} s: only {sorted(ready)}\n{fleet.logs()}")
        if remaining <= 0:
            pytest.fail(f"vehicles not ready after {timeout:.0f} s: only {sorted(ready)}\n{fleet.logs()}")
        sample = json.loads(payload)
        if (sample.get("estimator") or {}).get("converged") and sample.get("state") == "IDLE":
            ready.add(key.split("/")[1])


def final_position(truth: Path) -> tuple[float, float]:
    with truth.open() as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["x"]), float(rows[-1]["y"])


def test_three_crawlers_finish_their_own_trajectories(
    fleet: Fleet, capsys: pytest.CaptureFixture[str]
) -> None:
    telemetry: dict[str, list[dict[str, Any]]] = defaultdict(list)
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    with Ground(client_config(None, [fleet.endpoint]), timeout=5.0) as ground:
        ground.subscribe("vtrack/*/telemetry", inbox)
        deadline = time.monotonic() + 90.0
        while ground.live_vehicles() != sorted(VEHICLES):
            assert time.monotonic() < deadline, f"not all vehicles joined the router\n{fleet.logs()}"
            time.sleep(0.2)
        wait_until_ready(fleet, inbox, timeout=60.0)
        for sim in fleet.sims.values():  # the crawlers' firmware is never starved by the vehicle computer
            realtime_process(sim.pid)

        uploads = {}
        for vehicle, length in VEHICLES.items():
            path = fleet.tmp / f"{vehicle}-line.json"
            path.write_text(json.dumps(trajectory_to_payload(line(length, SPEED))))
            uploads[vehicle] = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "station.main",
                    "upload",
                    str(path),
                    "--vehicle",
                    vehicle,
                    "--wait",
                    "--connect",
                    fleet.endpoint,
                    "--timeout",
                    "10",
                ],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        results = {vehicle: child.communicate(timeout=120) for vehicle, child in uploads.items()}
        while not inbox.empty():
            key, payload = inbox.get_nowait()
            telemetry[key.split("/")[1]].append(json.loads(payload))

    codes = fleet.stop()
    assert all(code == 0 for code in codes.values()), f"{codes}\n{fleet.logs()}"
    ids = {}
    for vehicle, (out, err) in results.items():
        assert uploads[vehicle].returncode == 0, f"{vehicle}: {out}{err}\n{fleet.logs()}"
        accepted, finished = out.splitlines()
        ids[vehicle] = accepted.split("trajectory ")[1].split(",")[0]
        assert finished.startswith(f"FINISHED: trajectory {ids[vehicle]}")
        rms_cm = float(finished.split("RMS position error ")[1].split(" cm")[0])
        assert rms_cm < 3.0, finished
        with capsys.disabled():
            print(f"\n{vehicle}: {finished}")
    assert len(set(ids.values())) == 3, ids

    for vehicle, samples in telemetry.items():
        seen = {s.get("trajectory_id") for s in samples}
        assert seen <= {None, ids[vehicle]}, f"{vehicle} reported another vehicle's trajectory: {seen}"
        assert any(s["state"] == "TRACKING" for s in samples) and samples[-1]["state"] == "FINISHED"
    assert sorted(telemetry) == sorted(VEHICLES), "telemetry from every vehicle reaches the ground station"
    for vehicle, length in VEHICLES.items():  # each crawler drove its own line, nobody else's
        x, y = final_position(fleet.tmp / f"{vehicle}-truth.csv")
        assert math.hypot(x - length, y) < 0.05, (
            f"{vehicle} ended at ({x:.3f}, {y:.3f}), its line ends at {length}"
        )

    recordings = list((fleet.tmp / "crawler2").glob("crawler2-*.rrd"))
    assert len(recordings) == 1, recordings
    assert main(["review", str(recordings[0]), "--summary"]) == 0
    summary = capsys.readouterr().out
    assert f"trajectory   {ids['crawler2']} from " in summary
    assert "-> TRACKING" in summary and "-> FINISHED" in summary
    assert "faults       none" in summary
