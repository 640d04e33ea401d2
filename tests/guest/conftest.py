"""What the tests inside the guest share (tools/vm.py boots it; tests/test_vm.py collects the results):
the crawler on can0 behind its USB-CAN adapter, SocketCAN interfaces made with iproute2 as root, the
bench's settings for an emulated machine.

The crawler stand-in runs on the host, outside the guest (tools/vm.py CrawlerLine), for the whole boot:
the guest's can0 is its slcan adapter, its truth CSV is read through the share. Each bench starts the
service only, and drives trajectories given in the vehicle's frame from wherever the crawler is."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from harness.testbench import Bench, read_truth, truth_errors
from vtrack.geometry import Pose2D
from vtrack.trajectory import Trajectory

if os.environ.get("VTRACK_IN_GUEST") != "1":
    pytest.skip("guest tests run inside the VM (tests/test_vm.py boots it)", allow_module_level=True)

CAN0 = os.environ["VTRACK_CRAWLER_IFACE"]  # the crawler's adapter (tools/vm.py CRAWLER_IFACE)

# The control rate of the service in the guest (see docs/bridge.md, "On a vehicle computer"): under TCG
# the loop costs ~1 ms per cycle and ~53 us per received frame times 12; at 25 Hz beside pytest, candump
# and a doctor it overran 51-130 times per 10 s, at 10 Hz 14 times in 3 min. A vehicle computer must
# hold the DBC's cycle (the host tests run the loop at it).
GUEST_RATE_HZ = 10.0
# How long the service may take to come up (zenoh reachable): 39-100 s from pytest's start measured
# in the guest with the crawler outside it; 4-7 min on a loaded host in earlier runs.
STARTUP_S = 900.0


def guest_bridge_toml() -> str:
    """The service's configuration for the guest: sensor timeouts of a second, and its threads other
    than the loop at the ordinary scheduler.

    Under TCG the CAN receiver alone takes ~60 % of an emulated CPU (6 % on the host); at SCHED_FIFO 40
    it starved the kernel's tty workers that carry the slcan adapter's frames (SCHED_OTHER kworkers):
    the loop overran 30-113 times per 10 s, heard no crawler for >1 s and its transmit queue filled.
    With `threads_priority = 0`: no overrun in 50 s (tools/vm.py run, 25 Hz, measured per thread from
    /proc). Frames still reach the service up to ~1 s late when another process starts beside it (a
    `vtrack doctor`: "sensor(s) silent: pose" at the bench's 0.4 s), so each sensor may be silent 1 s."""
    sensors = "".join(f"{name}_timeout_s = 1.0\n" for name in ("belts", "gyro", "ground_velocity", "pose"))
    return f"[sensors]\n{sensors}[realtime]\nthreads_priority = 0\n"


def socketcan_env(channel: str) -> dict[str, str]:
    """python-can's environment configuration of a socketcan bus on `channel`."""
    return {"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": channel, "CAN_CONFIG": "{}"}


def ip(*args: str) -> None:
    """iproute2's ip, failing with its message."""
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def ifindex(name: str) -> int:
    """The kernel's index of a network interface."""
    with open(f"/sys/class/net/{name}/ifindex") as f:
        return int(f.read())


def adapter(action: str) -> None:
    """The crawler's USB-CAN adapter plugged in ("plug": slcand, a new can0, up) or pulled out
    ("unplug"), by the same script that plugged it in at boot (tools/vm.py ADAPTER_SCRIPT)."""
    subprocess.run(["sh", str(Path(os.environ["VTRACK_VM_SHARE"]) / "adapter.sh"), action], check=True,
                   capture_output=True, text=True)


def crawler_bench(workdir: Path, bridge_args: list[str]) -> Bench:
    """A bench of the service alone on can0, with the host's crawler stand-in as its crawler."""
    bench = Bench(workdir, bridge_args=bridge_args, bridge_env=socketcan_env(CAN0), startup_s=STARTUP_S)
    bench.truth_path = Path(os.environ["VTRACK_CRAWLER_TRUTH"])
    return bench


def crawler_pose(bench: Bench, after: float) -> Pose2D:
    """The crawler's true pose in the first truth row newer than `after` (Unix time)."""
    end = time.monotonic() + 60.0
    while True:
        truth = read_truth(bench.truth_path)
        if truth and truth["wall"][-1] > after:
            i = int(np.searchsorted(truth["wall"], after, side="right"))
            return Pose2D(float(truth["x"][i]), float(truth["y"][i]), float(truth["theta"][i]))
        assert time.monotonic() < end, "no truth rows from the crawler stand-in"
        time.sleep(0.2)


def placed_errors(bench: Bench, trajectory: Trajectory, pose: Pose2D, accepted_wall: float) -> np.ndarray:
    """truth_errors of a vehicle-frame trajectory placed at the crawler's pose of its upload."""
    return truth_errors(bench.truth(), trajectory.transformed(pose), accepted_wall)


def phase(what: str, since: float) -> None:
    """One line of a guest bench's progress (pytest -s shows it live in the share's guest-output.txt):
    how long each step took in the emulated guest."""
    print(f"[guest {time.strftime('%H:%M:%S')}] {what} after {time.monotonic() - since:.0f} s", flush=True)
