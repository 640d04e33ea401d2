"""End to end: `vtrack-sim` and `vtrack-bridge` as two processes on a udp_multicast CAN bus, driven over
zenoh, with systemd's notification protocol on a real AF_UNIX datagram socket; the simulator's ground
truth CSV is the judge."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from rerun.chunk import RrdReader

from harness.testbench import GROUP, TOLERANT_SENSORS_TOML, Bench, truth_errors, zenoh_test_config
from vtrack.paths import figure_eight, line
from vtrack.payload import trajectory_to_payload

pytestmark = pytest.mark.slow

def tolerant_config(tmp_path: Path) -> list[str]:
    path = tmp_path / "bridge.toml"
    path.write_text(TOLERANT_SENSORS_TOML)
    return ["--config", str(path)]


class ServiceManager:
    """systemd's side of sd_notify: a bound AF_UNIX datagram socket read continuously by a thread."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.messages: list[str] = []
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(address)
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self._sock.recv(4096).decode())
            except TimeoutError:
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


@pytest.fixture
def manager(tmp_path: Path) -> Iterator[ServiceManager]:
    service_manager = ServiceManager(str(tmp_path / "notify.sock"))
    yield service_manager
    service_manager.close()


def _upload_until_tracking(bench: Bench, payload: dict) -> tuple[dict, dict]:
    """Upload; the reply and the TRACKING status that the upload itself caused (not an older one)."""
    before = time.time()
    reply = bench.upload(payload)
    assert reply["accepted"], reply
    return reply, bench.wait_status(lambda s: s["state"] == "TRACKING", 10.0, after=before)


def _truth_until(bench: Bench, wall: float, timeout: float = 30.0) -> dict[str, np.ndarray]:
    """The simulator's truth once it holds rows past Unix time `wall` (it is written as the run goes:
    a fixed sleep would assume how fast this machine writes it)."""
    end = time.monotonic() + timeout
    while True:
        truth = bench.truth()
        if truth.get("wall", np.zeros(0)).size and truth["wall"][-1] > wall:
            return truth
        assert time.monotonic() < end, f"no truth rows past {wall:.3f} after {timeout} s"
        time.sleep(0.1)


def _speed_after(truth: dict[str, np.ndarray], wall: float) -> float:
    """The true speed of the vehicle centre at Unix time `wall`."""
    i = int(np.searchsorted(truth["wall"], wall))
    return float(math.hypot(truth["vx"][i], truth["vy"][i]))


def test_figure_eight_over_zenoh_to_finished_then_sigterm_brakes_and_exits_0(
    tmp_path: Path, manager: ServiceManager
) -> None:
    trajectory = figure_eight(1.5, 0.3)
    env = {"NOTIFY_SOCKET": manager.address, "WATCHDOG_USEC": "400000"}
    with Bench(tmp_path, bridge_args=["--log-dir", str(tmp_path), *tolerant_config(tmp_path)],
               bridge_env=env) as bench:
        bench.start()
        bench.wait_ready()
        first, accepted = _upload_until_tracking(bench, trajectory_to_payload(trajectory))
        bad = trajectory_to_payload(trajectory)
        bad["samples"]["v"][10] = -0.1
        refused = bench.upload(bad)
        assert refused["accepted"] is False and "must be > 0" in refused["error"]
        assert bench.wait_telemetry(lambda s: True, 5.0)["trajectory_id"] == first["id"], "undisturbed"
        end = bench.wait_state(["FINISHED", "FAULT", "STOPPED"], trajectory.duration + 20.0)
        assert end["state"] == "FINISHED", bench.log_tail()
        errors = truth_errors(bench.truth(), trajectory, accepted["wall"])
        rms = float(np.sqrt(np.mean(errors**2)))
        print(f"\ne2e figure-eight on concrete over udp_multicast: RMS {1e3 * rms:.1f} mm, "
              f"max {1e3 * errors.max():.1f} mm ({errors.size} truth rows); loop {end['loop']}")
        assert errors.size > 100 * trajectory.duration * 0.9
        assert rms < 0.03

        # Now moving again; SIGTERM must brake the crawler (not leave it to the firmware's timeout).
        assert bench.upload(trajectory_to_payload(line(2.0, 0.3)) | {"frame": "vehicle"})["accepted"]
        bench.wait_telemetry(lambda s: s["state"] == "TRACKING" and s["v_ox"] > 0.25, 10.0)
        sent = bench.kill_bridge(signal.SIGTERM)
        assert bench.bridge is not None and bench.bridge.wait(60) == 0
        truth = _truth_until(bench, sent + 0.5)
    assert _speed_after(truth, sent) > 0.25
    stopped = _speed_after(truth, sent + 0.3)
    print(f"speed 0.2 / 0.3 s after SIGTERM: {_speed_after(truth, sent + 0.2):.3f} / {stopped:.3f} m/s")
    # The firmware's own timeout alone (200 ms, then braking at 2 m/s^2) would still leave ~0.1 m/s at 0.3 s.
    assert stopped < 0.02, "braked by the bridge within 0.3 s"

    notes = list(manager.messages)
    assert notes[0].startswith("READY=1\nSTATUS=IDLE")
    statuses = [n for n in notes if n.startswith("STATUS=")]
    assert any("TRACKING" in n for n in statuses) and any("FINISHED" in n for n in statuses)
    assert sum(n == "WATCHDOG=1" for n in notes) > 20, "WATCHDOG=1 every 0.2 s from the loop"
    assert any(n.startswith("STOPPING=1") for n in notes)
    # The recording was flushed and closed: it reads back, with the run in it.
    (recording,) = tmp_path.glob("crawler1-*.rrd")
    entities = {chunk.entity_path for chunk in RrdReader(recording).stream().to_chunks()}
    assert {"/world/path/desired", "/error/position_cm", "/events"} <= entities


def test_sigkill_mid_run_the_firmware_brakes_within_250_ms(tmp_path: Path) -> None:
    with Bench(tmp_path) as bench:
        bench.start()
        bench.wait_ready()
        assert bench.upload(trajectory_to_payload(line(3.0, 0.3)))["accepted"]
        bench.wait_telemetry(lambda s: s["state"] == "TRACKING" and s["v_ox"] > 0.28, 15.0)
        killed = bench.kill_bridge(signal.SIGKILL)
        assert bench.bridge is not None and bench.bridge.wait(30) == -signal.SIGKILL
        truth = _truth_until(bench, killed + 0.8)
    before = _speed_after(truth, killed)
    rows = truth["wall"] > killed
    speed = np.hypot(truth["vx"][rows], truth["vy"][rows])
    wall = truth["wall"][rows]
    braking = wall[np.flatnonzero(speed < before - 0.005)[0]] - killed  # decelerating from then on
    stopped = wall[np.flatnonzero(speed < 0.01)[0]] - killed
    print(f"\nSIGKILL at {before:.3f} m/s: braking after {1e3 * braking:.0f} ms, standstill after "
          f"{1e3 * stopped:.0f} ms")
    assert before > 0.2
    assert braking <= 0.25, "the firmware's 200 ms command timeout brakes the crawler"
    assert stopped < 0.5


def test_zenoh_unreachable_mid_run_control_goes_on(tmp_path: Path) -> None:
    """The bridge is a zenoh client of a router the test holds; the router goes away mid-run."""
    router_port = Bench(tmp_path / "probe").zenoh_port

    def router() -> zenoh.Session:
        return zenoh.open(zenoh_test_config("router", listen=[f"tcp/127.0.0.1:{router_port}"]))

    client = {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{router_port}"]},
              "scouting": {"multicast": {"enabled": False}}}
    trajectory = figure_eight(1.2, 0.3)
    hub = router()
    try:
        with Bench(tmp_path, zenoh_bridge=client, bridge_args=tolerant_config(tmp_path)) as bench:
            bench.zenoh_port = router_port
            bench.start_sim()
            bench.start_bridge()
            bench.wait_ready()
            _, accepted = _upload_until_tracking(bench, trajectory_to_payload(trajectory))
            bench.detach()
            hub.close()  # zenoh is gone: no router, no ground station
            time.sleep(trajectory.duration + 3.0)
            hub = router()
            bench.attach()  # the bridge's client session comes back by itself
            # A sample made since the router came back, once the run has ended (it may still be ending
            # on a slow machine).
            final = bench.wait_state(["FINISHED", "FAULT", "STOPPED"], 60.0)
            truth = bench.truth()
            log = (tmp_path / "bridge.log").read_text()
    finally:
        hub.close()
    assert final["state"] == "FINISHED" and "TRACKING -> FINISHED" in log
    errors = truth_errors(truth, trajectory, accepted["wall"])
    print(f"\nzenoh gone mid-run: FINISHED anyway, RMS {1e3 * float(np.sqrt(np.mean(errors**2))):.1f} mm")
    assert float(np.sqrt(np.mean(errors**2))) < 0.03


def test_refused_realtime_runs_on_and_sigterm_beside_a_stopping_crawler_is_a_clean_stop(
        tmp_path: Path) -> None:
    """[realtime] the kernel refuses: one warning per key, the service runs on. Then the crawler and the
    bridge are stopped together (as Ctrl-C in one shell does): a clean stop, no ERROR, no FAULT."""
    config = tmp_path / "bridge.toml"
    refused = "[realtime]\npriority = 150\nthreads_priority = 0\ncpu_affinity = [4096]\n"
    config.write_text(TOLERANT_SENSORS_TOML + refused)
    with Bench(tmp_path, bridge_args=["--config", str(config)]) as bench:
        bench.start()
        ready = bench.wait_ready()
        assert ready["realtime"]["policy"] == "OTHER" and len(ready["realtime"]["refused"]) == 2
        before = time.time()
        assert bench.command("stop")["accepted"]
        bench.wait_status(lambda s: s["state"] == "STOPPED", 10.0, after=before)
        assert bench.sim is not None and bench.bridge is not None
        bench.sim.send_signal(signal.SIGTERM)
        bench.kill_bridge(signal.SIGTERM)
        assert bench.bridge.wait(60) == 0
        log = (tmp_path / "bridge.log").read_text()
    warnings = [line for line in log.splitlines() if " WARNING " in line and "realtime." in line]
    assert len(warnings) == 2, log
    assert any("realtime.priority = 150 refused by the system" in w for w in warnings)
    assert any("realtime.cpu_affinity = [4096] refused by the system" in w for w in warnings)
    assert f"CAN bus open: interface udp_multicast, channel {GROUP}" in log
    assert " ERROR " not in log and "FAULT" not in log, log


def test_ground_station_commands_started_on_the_vehicle_computer_do_not_fault_it(tmp_path: Path) -> None:
    """The issue's `vtrack watch` on the vehicle computer faulted a stopped vehicle (its imports starved
    the service). Four ground-station commands at once beside a STOPPED vehicle at the default sensor
    timeouts: the service's real-time loop and threads, and the hiccup tolerance, keep it STOPPED."""
    with Bench(tmp_path) as bench:
        bench.start()
        priority = bench.realtime_sim()
        ready = bench.wait_ready()
        if priority.startswith("ordinary") or ready["realtime"]["policy"] != "FIFO":
            pytest.skip(f"real-time scheduling not permitted here (simulator at {priority})")
        before = time.time()
        assert bench.command("stop")["accepted"]
        bench.wait_status(lambda s: s["state"] == "STOPPED", 10.0, after=before)
        endpoint = f"tcp/127.0.0.1:{bench.zenoh_port}"
        argv = [sys.executable, "-m", "station.main", "status", "--vehicle", "crawler1",
                "--connect", endpoint]
        commands = [subprocess.Popen(argv, cwd=bench.workdir, env=bench.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True) for _ in range(4)]
        outputs = [proc.communicate(timeout=180)[0] for proc in commands]
        after = bench.wait_telemetry(lambda s: True, 10.0)
    assert all(proc.returncode == 0 for proc in commands), outputs
    assert all("crawler1: STOPPED" in out for out in outputs), outputs
    assert after["state"] == "STOPPED", after["reason"]


def test_a_bus_off_error_frame_faults_once_reopens_and_a_reset_makes_it_ready(tmp_path: Path) -> None:
    """A bus-off error frame (as a real adapter's kernel driver sends) on the service's udp_multicast bus:
    the supervisor reopens within a cycle or two, yet the loop FAULTs on it (it never misses an episode),
    one ERROR, no traceback; a reset then makes the vehicle ready again."""
    import can

    with Bench(tmp_path, bridge_args=tolerant_config(tmp_path)) as bench:
        bench.start()
        bench.wait_ready()
        sent = time.time()
        with can.Bus(interface="udp_multicast", channel=GROUP, port=bench.can_port, hop_limit=0) as bus:
            bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
        fault = bench.wait_status(lambda s: s["state"] == "FAULT", 10.0, after=sent)
        back = bench.wait_telemetry(lambda s: s["can"]["healthy"] and s["can"]["reopens"] >= 1, 10.0)
        assert back["state"] == "FAULT" and back["can"]["errors"] == 1
        reset = time.time()
        assert bench.command("reset")["accepted"]
        bench.wait_telemetry(lambda s: s["state"] == "IDLE" and s["ready"], 20.0, after=reset)
        log = (tmp_path / "bridge.log").read_text()
    assert fault["reason"] == "CAN bus error: bus-off error frame"
    assert log.count("CAN bus error (braking, reopening)") == 1 and "Traceback" not in log
