"""A two-process test bench: `vtrack-sim` and `vtrack-bridge` on a udp_multicast CAN bus, driven over zenoh.

This is how the end-to-end tests and tools/bench_loop.py run the real service against the simulated
crawler on machines without SocketCAN: two processes on an interface-local IPv6 multicast group
(hop limit 0, a port of their own), the bridge's zenoh API on a loopback port of its own, the
simulator's ground truth in a CSV file. Nothing here is used by the service itself.
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from bridge.realtime import set_fifo_threads, threads_of
from vtrack.metrics import desired_at
from vtrack.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"

# Sensor timeouts for runs of separate processes paced by the wall clock on shared cores: a scheduling
# stall of a simulator process longer than the 50 ms belt/gyro defaults is a real silence to the bridge
# (and a FAULT, as it should be; 120 ms stalls were seen in CI). Runs that judge tracking, zenoh and
# signals over the bus use these; the lockstep tests check the default timeouts exactly.
TOLERANT_SENSORS_TOML = ("[sensors]\nbelts_timeout_s = 0.3\ngyro_timeout_s = 0.3\n"
                         "ground_velocity_timeout_s = 0.3\npose_timeout_s = 0.4\n")


SIM_PRIORITY = 70  # the simulated crawler's firmware, above the service's loop (50)


def realtime_process(pid: int, priority: int = SIM_PRIORITY) -> str:
    """SCHED_FIFO for every thread of a simulator process, where permitted: on a crawler the firmware has
    a processor of its own; on a shared test machine it must not be the part that starves (its frames
    would come in bursts no crawler sends). What was done, or why not."""
    try:
        set_fifo_threads(priority, threads_of(pid))
    except OSError as exc:
        return f"ordinary priority ({exc.strerror})"
    return f"SCHED_FIFO {priority}"


def sim_command(*args: str) -> list[str]:
    """vtrack-sim with `args`, run by this Python from the checkout (no installed entry point needed)."""
    return [sys.executable, "-c", "from sim.cli import main; raise SystemExit(main())", *args]


def free_tcp_port() -> int:
    """A loopback TCP port free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port free right now (each bench's multicast bus gets its own)."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::", 0))
        return s.getsockname()[1]


def udp_can_env(port: int) -> dict[str, str]:
    """python-can's environment configuration of a private udp_multicast bus."""
    return {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": GROUP,
            "CAN_CONFIG": json.dumps({"hop_limit": 0, "port": port})}


def zenoh_test_config(mode: str, **endpoints: list[str]) -> zenoh.Config:
    """A zenoh configuration for tests: `mode`, the given "listen"/"connect" endpoint lists, multicast
    scouting off (nothing leaves the machine)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    for kind, values in endpoints.items():
        config.insert_json5(f"{kind}/endpoints", json.dumps(values))
    return config


def zenoh_client_config(port: int) -> zenoh.Config:
    """A client session to a loopback endpoint, multicast scouting off."""
    return zenoh_test_config("client", connect=[f"tcp/127.0.0.1:{port}"])


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """The simulator's ground-truth CSV as columns (numeric ones as float arrays)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    columns: dict[str, np.ndarray] = {}
    if not rows:
        return columns
    for name in rows[0]:
        values = [row[name] for row in rows if row[name] is not None]
        try:
            columns[name] = np.asarray(values, dtype=float)
        except ValueError:
            columns[name] = np.asarray(values)
    return columns


def truth_errors(truth: dict[str, np.ndarray], trajectory: Trajectory, accepted_wall: float) -> np.ndarray:
    """Position errors (m) of the true vehicle centre against a world-frame trajectory at the same time.

    The trajectory's t = 0 is its acceptance, given as Unix time (the `wall` of the TRACKING status) and
    placed on the simulation's timeline through the truth CSV's wall column; the rows cover the
    trajectory's duration.
    """
    t0 = float(np.interp(accepted_wall, truth["wall"], truth["t"]))
    rows = (truth["t"] >= t0) & (truth["t"] <= t0 + trajectory.duration)
    desired = desired_at(trajectory.arrays(), truth["t"][rows] - t0)
    return np.hypot(truth["x"][rows] - desired["x"], truth["y"][rows] - desired["y"])


class Bench:
    """vtrack-sim and vtrack-bridge as processes; a zenoh client to upload, command and watch."""

    def __init__(
        self,
        workdir: str | Path,
        *,
        sim_args: Sequence[str] = ("--ground", "concrete"),
        bridge_args: Sequence[str] = (),
        can_port: int | None = None,
        vehicle_id: str = "crawler1",
        bridge_env: dict[str, str] | None = None,
        zenoh_bridge: dict[str, Any] | None = None,
        startup_s: float = 30.0,
    ) -> None:
        """startup_s: how long the processes may take to come up (zenoh reachable): longer in an
        emulated guest, where the first imports over 9p take a minute."""
        self.startup_s = startup_s
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.truth_path = self.workdir / "truth.csv"
        self.vehicle_id = vehicle_id
        self.zenoh_port = free_tcp_port()
        self.can_port = can_port if can_port is not None else free_udp_port()
        self.env = {**os.environ, **udp_can_env(self.can_port), "PYTHONPATH": str(ROOT)}
        self._sim_args = list(sim_args)
        self._bridge_args = list(bridge_args)
        self._bridge_env = dict(bridge_env or {})
        self._zenoh_bridge = zenoh_bridge
        self.sim: subprocess.Popen[bytes] | None = None
        self.bridge: subprocess.Popen[bytes] | None = None
        self.session: zenoh.Session | None = None
        self._logs: list[IO[bytes]] = []
        self.telemetry: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self.status: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self.latest: dict[str, Any] = {}

    def _spawn(self, name: str, argv: list[str],
               extra_env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = open(self.workdir / f"{name}.log", "wb")  # noqa: SIM115 (closed in close())
        self._logs.append(log)
        return subprocess.Popen(argv, env={**self.env, **(extra_env or {})}, cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT)

    def start_sim(self) -> None:
        self.sim = self._spawn("sim", sim_command(*self._sim_args, "--truth", str(self.truth_path)))

    def realtime_sim(self, priority: int = SIM_PRIORITY) -> str:
        """The running simulator at real-time priority (`realtime_process`); what was done."""
        if self.sim is None or self.sim.poll() is not None:
            return "no simulator running"
        return realtime_process(self.sim.pid, priority)

    def start_bridge(self, *, connect: bool = True) -> None:
        """Start vtrack-bridge; its zenoh peer listens on `zenoh_port` unless `zenoh_bridge` says otherwise.

        connect: open the test's client session to it (False when the bridge is itself a client).
        """
        zenoh_file = self.workdir / "zenoh-bridge.json5"
        zenoh_file.write_text(json.dumps(self._zenoh_bridge or {
            "mode": "peer",
            "listen": {"endpoints": [f"tcp/127.0.0.1:{self.zenoh_port}"]},
            "scouting": {"multicast": {"enabled": False}},
        }))
        self.bridge = self._spawn("bridge", [
            sys.executable, "-m", "bridge", "--vehicle-id", self.vehicle_id,
            "--zenoh-config", str(zenoh_file), *self._bridge_args,
        ], self._bridge_env)
        if connect:
            self.attach(zenoh_client_config(self.zenoh_port))

    def attach(self, config: zenoh.Config | None = None) -> None:
        """Open the test's zenoh session (retrying while it fails) and follow telemetry and status."""
        self.session = self._connect(config or zenoh_client_config(self.zenoh_port))

    def start(self) -> Bench:
        """The simulator first (it is the crawler), then the bridge, then the zenoh client."""
        self.start_sim()
        self.start_bridge()
        return self

    def _connect(self, config: zenoh.Config) -> zenoh.Session:
        end = time.monotonic() + self.startup_s
        while True:
            try:
                session = zenoh.open(config)
                break
            except zenoh.ZError:
                self._check_alive()
                if time.monotonic() > end:
                    raise
                time.sleep(0.1)
        prefix = f"vtrack/{self.vehicle_id}"
        session.declare_subscriber(f"{prefix}/telemetry", lambda s: self.telemetry.put(_json(s)))
        session.declare_subscriber(f"{prefix}/status", lambda s: self.status.put(_json(s)))
        return session

    def detach(self) -> None:
        """Close the test's zenoh session."""
        if self.session is not None:
            self.session.close()
            self.session = None

    def log_tail(self, name: str = "bridge", lines: int = 20) -> str:
        """The end of a process's output (for failure messages)."""
        path = self.workdir / f"{name}.log"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""

    def _check_alive(self) -> None:
        for name, proc in (("sim", self.sim), ("bridge", self.bridge)):
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(f"vtrack-{name} exited with {proc.returncode}:\n{self.log_tail(name)}")

    def next_telemetry(self, timeout: float = 1.0) -> dict[str, Any] | None:
        try:
            self.latest = self.telemetry.get(timeout=timeout)
        except queue.Empty:
            self._check_alive()
            return None
        return self.latest

    def wait_telemetry(self, condition: Any, timeout: float, *, after: float | None = None) -> dict[str, Any]:
        """The first telemetry sample satisfying condition(sample) that the bridge made after `after`
        (Unix time; default: now), or TimeoutError with the latest.

        Samples queued before the event a test waits on are stale: their "wall" is older than the event,
        so they are skipped, never returned."""
        return self._wait(self.next_telemetry, condition, timeout, time.time() if after is None else after)

    def wait_status(self, condition: Any, timeout: float, *, after: float | None = None) -> dict[str, Any]:
        """The first status message newer than `after` (default: now) satisfying condition(message)."""
        def next_status(timeout: float) -> dict[str, Any] | None:
            try:
                return self.status.get(timeout=timeout)
            except queue.Empty:
                self._check_alive()
                return None
        return self._wait(next_status, condition, timeout, time.time() if after is None else after)

    def _wait(self, receive: Any, condition: Any, timeout: float, after: float) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            message = receive(timeout=min(0.5, max(0.01, end - time.monotonic())))
            if message is not None and message.get("wall", -math.inf) > after and condition(message):
                return message
        raise TimeoutError(f"no message newer than {after:.3f} satisfied the condition in {timeout} s; "
                           f"latest telemetry: {self.latest}")

    def wait_ready(self, timeout: float = 60.0) -> dict[str, Any]:
        """Until the bridge reports itself ready for an upload (sensors fresh, estimator converged).

        The simulator is raised to real-time priority first where permitted: on a crawler the firmware
        has a processor of its own, and a simulator starved by the (real-time) service and the other
        work of a shared machine sends its frames in bursts no crawler would (the estimator was seen
        to diverge on them under a load average of 19)."""
        self.realtime_sim()
        return self.wait_telemetry(lambda s: s.get("ready"), timeout)

    def wait_state(self, states: Iterable[str], timeout: float, *,
                   after: float | None = None) -> dict[str, Any]:
        wanted = set(states)
        return self.wait_telemetry(lambda s: s.get("state") in wanted, timeout, after=after)

    def query(self, key: str, payload: str, timeout: float = 10.0) -> dict[str, Any]:
        assert self.session is not None
        for reply in self.session.get(f"vtrack/{self.vehicle_id}/{key}", payload=payload, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
        return {"accepted": False, "error": "no reply"}

    def upload(self, payload: dict[str, Any] | str) -> dict[str, Any]:
        return self.query("trajectory", payload if isinstance(payload, str) else json.dumps(payload))

    def command(self, name: str) -> dict[str, Any]:
        return self.query("command", json.dumps({"command": name}))

    def kill_bridge(self, sig: int = signal.SIGKILL) -> float:
        """Send `sig` to the bridge; returns the Unix time it was sent (the truth CSV's wall column)."""
        assert self.bridge is not None
        sent = time.time()
        self.bridge.send_signal(sig)
        return sent

    def truth(self) -> dict[str, np.ndarray]:
        return read_truth(self.truth_path)

    def close(self) -> None:
        self.detach()
        for proc in (self.bridge, self.sim):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
        for log in self._logs:
            log.close()

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _json(sample: zenoh.Sample) -> dict[str, Any]:
    return json.loads(sample.payload.to_string())
