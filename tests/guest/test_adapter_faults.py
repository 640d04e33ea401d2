"""A USB-CAN adapter's faults, for real, in the guest: the service's interface goes down and up, the
adapter is unplugged and plugged in again (can0 gone, a new can0 with a new ifindex), its transmit
queue fills, a bus-off error frame arrives.

can0 is the crawler's slcan adapter (tools/vm.py CrawlerLine): the crawler stand-in runs on the host
and keeps running through each fault, and its firmware brakes when the commands stop (200 ms). Each
fault, while the crawler drives a trajectory, must leave the service alive, FAULT with the cause in its
status, one ERROR in its log and no traceback, the bus reopened by itself once the interface is back,
no resumed trajectory, and a new one after a reset that finishes."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from harness.testbench import Bench
from tests.guest.conftest import (
    CAN0,
    GUEST_RATE_HZ,
    STARTUP_S,
    adapter,
    crawler_bench,
    guest_bridge_toml,
    ifindex,
    ip,
    phase,
)
from vtrack.paths import line
from vtrack.payload import trajectory_to_payload

FAULT_HELD_S = 3.0  # how long each fault lasts


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    workdir = tmp_path_factory.mktemp("faults")
    config = workdir / "bridge.toml"
    config.write_text(guest_bridge_toml())
    with crawler_bench(workdir, ["--config", str(config), "--rate", str(GUEST_RATE_HZ)]) as bench:
        started = time.monotonic()
        bench.start_bridge()
        bench.wait_ready(STARTUP_S)
        phase("the service ready", started)
        yield bench


def _speed_since(bench: Bench, wall: float, timeout: float = 60.0) -> tuple[float, float]:
    """The crawler's true speed at `wall` and the highest since `wall` + 1 s (truth rows past it)."""
    end = time.monotonic() + timeout
    while True:
        truth = bench.truth()
        if truth.get("wall", np.zeros(0)).size and truth["wall"][-1] > wall + 1.5:
            break
        assert time.monotonic() < end, "no truth rows after the fault"
        time.sleep(0.2)
    speed = np.hypot(truth["vx"], truth["vy"])
    at = float(speed[int(np.searchsorted(truth["wall"], wall))])
    return at, float(speed[truth["wall"] > wall + 1.0].max())


def _errors_logged(bench: Bench) -> int:
    return (bench.workdir / "bridge.log").read_text().count("CAN bus error (braking, reopening)")


def _episode(bench: Bench, fault: Callable[[], None], recover: Callable[[], None],
             causes: tuple[str, ...]) -> dict:
    """Drive, fault, hold, recover; the checks every fault shares. Returns the FAULT status."""
    errors_before = _errors_logged(bench)
    started = time.monotonic()
    before = time.time()
    assert bench.upload(trajectory_to_payload(line(6.0, 0.3)) | {"frame": "vehicle"})["accepted"]
    bench.wait_telemetry(lambda s: s["state"] == "TRACKING" and s["v_ox"] > 0.2, 120.0, after=before)
    faulted_at = time.time()
    fault()
    status = bench.wait_status(lambda s: s["state"] == "FAULT", 60.0, after=faulted_at)
    phase(f"FAULT: {status['reason']}", started)
    assert any(cause in status["reason"] for cause in causes), status["reason"]
    moving, after = _speed_since(bench, faulted_at)
    assert moving > 0.2 and after < 0.02, f"the crawler stops (firmware timeout): {moving:.3f} -> {after:.3f}"
    held = time.time() + FAULT_HELD_S
    while time.time() < held:
        assert bench.bridge is not None and bench.bridge.poll() is None, "the service stays alive"
        time.sleep(0.5)
    recovered_at = time.time()
    recover()
    back = bench.wait_telemetry(lambda s: s["can"]["healthy"], 120.0, after=recovered_at)
    assert back["state"] == "FAULT", "no trajectory resumes by itself"
    assert _speed_since(bench, recovered_at)[1] < 0.02, "the crawler stays stopped"
    log = (bench.workdir / "bridge.log").read_text()
    assert _errors_logged(bench) == errors_before + 1, "one ERROR for the episode"
    assert "Traceback" not in log
    print(f"CAN side after the episode: {back['can']}; loop {back['loop']}")
    # A reset, then a new trajectory finishes.
    reset_at = time.time()
    assert bench.command("reset")["accepted"]
    bench.wait_telemetry(lambda s: s["state"] == "IDLE" and s["ready"], 120.0, after=reset_at)
    uploaded = time.time()
    assert bench.upload(trajectory_to_payload(line(0.6, 0.3)) | {"frame": "vehicle"})["accepted"]
    end = bench.wait_state(["FINISHED", "FAULT", "STOPPED"], 120.0, after=uploaded)
    phase(f"the new trajectory {end['state']}", started)
    assert end["state"] == "FINISHED", end["reason"]
    return status


def test_interface_down_mid_run_and_up_again(bench: Bench) -> None:
    _episode(bench, lambda: ip("link", "set", CAN0, "down"), lambda: ip("link", "set", CAN0, "up"),
             (f"CAN interface {CAN0} is down",))


def test_adapter_unplugged_and_plugged_in_again_with_a_new_ifindex(bench: Bench) -> None:
    """slcand stopped: the line discipline goes, and with it can0, as when a USB adapter is pulled out;
    slcand again: a new can0 (a new ifindex) on the same line."""
    old = ifindex(CAN0)
    _episode(bench, lambda: adapter("unplug"), lambda: adapter("plug"),
             (f"CAN interface {CAN0} is gone", f"CAN interface {CAN0} is down"))
    assert ifindex(CAN0) != old


def test_transmit_queue_full(bench: Bench) -> None:
    """ENOBUFS from a real mechanism: a queueing discipline on can0 that holds no frame (pfifo limit 0,
    no bypass), as a controller's queue that nobody acknowledges stays full; removed again after."""
    def tc(*args: str) -> None:
        subprocess.run(["tc", "qdisc", *args], check=True, capture_output=True, text=True)

    _episode(bench, lambda: tc("add", "dev", CAN0, "root", "pfifo", "limit", "0"),
             lambda: tc("del", "dev", CAN0, "root"), (f"CAN transmit queue of {CAN0} is full",))


def test_a_bus_off_error_frame(bench: Bench) -> None:
    """The adapter's bus-off cannot be produced here (no wires), but the kernel delivers an error frame
    sent on can0 (cansend, CAN_ERR_FLAG | CAN_ERR_BUSOFF) to every local socket that asks for error
    frames, as python-can's does: the service treats it as a real bus-off (FAULT, reopen) and the bus
    works again at once."""
    _episode(bench, lambda: subprocess.run(["cansend", CAN0, "20000040#0000000000000000"], check=True),
             lambda: None, ("bus-off error frame",))
