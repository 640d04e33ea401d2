"""What the tests inside the guest share (tools/vm.py boots it; tests/test_vm.py collects the results):
SocketCAN interfaces made with iproute2 as root, the bench's settings for an emulated machine."""

from __future__ import annotations

import os
import subprocess

import pytest

from harness.testbench import TOLERANT_SENSORS_TOML

if os.environ.get("VTRACK_IN_GUEST") != "1":
    pytest.skip("guest tests run inside the VM (tests/test_vm.py boots it)", allow_module_level=True)

# The control rate of the service in the guest (see docs/bridge.md, "On a vehicle computer"): at the
# DBC's 100 Hz a cycle took 3-18 ms of CPU under TCG (host idle to load 3), the loop at FIFO 50 overran
# 300-570 times per 10 s and so never slept, and the service's own receiver (FIFO 40) got no CPU beside
# the crawler stand-in (FIFO 70) on the other vCPU: "no crawler heard on the bus for more than 1 s".
# A vehicle computer must hold the DBC's cycle (the host tests run the loop at it).
GUEST_RATE_HZ = 25.0
# How long the processes may take to come up: alone in the guest the service took 4 min 21 s from its
# start to zenoh (host load 13); beside the simulator's start, more than 400 s. Bench.wait_ready then
# raises the crawler stand-in to SCHED_FIFO 70 (harness.testbench.SIM_PRIORITY), above the service's
# loop (50) and threads (40), as its own microcontroller would be; not before, as at real-time
# priority its minutes of imports starved the service's.
STARTUP_S = 900.0


SOFTIRQ_PRIORITY = 80  # the kernel's softirq threads, above every real-time process of the tests


@pytest.fixture(autouse=True, scope="session")
def softirq_above_the_tests() -> None:
    """ksoftirqd at SCHED_FIFO, as a real-time kernel runs it: a vcan frame is delivered to the
    receiving sockets in a softirq, which under TCG often outlasts its budget in the sender's context
    and is handed to ksoftirqd (SCHED_OTHER). The crawler stand-in at FIFO 70, behind real time and so
    never sleeping, then kept its vCPU's ksoftirqd from running: the service's receiver heard no frame
    for more than 1 s while candump's kernel timestamps had no gap above 0.1 s."""
    pids = subprocess.run(["pgrep", "-x", "ksoftirqd/[0-9]+"], capture_output=True, text=True).stdout.split()
    for pid in pids:
        subprocess.run(["chrt", "-f", "-p", str(SOFTIRQ_PRIORITY), pid], check=True, capture_output=True)


def guest_bridge_toml() -> str:
    """The service's configuration for the guest: the bench's tolerant sensor timeouts."""
    return TOLERANT_SENSORS_TOML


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
