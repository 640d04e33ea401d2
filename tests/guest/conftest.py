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
# DBC's 100 Hz a cycle took 3-18 ms of CPU under TCG (host load 0.4-3.8) and the loop overran 23-57 %
# of its cycles; at 25 Hz alone it overran 1 in ~350. (Beside the crawler stand-in it still overruns:
# the loop's cost is per frame decoded, and the stand-in runs behind real time; both measured there.)
# A vehicle computer must hold the DBC's cycle (the host tests run the loop at it).
GUEST_RATE_HZ = 25.0
# How long the processes may take to come up: alone in the guest the service took 4 min 21 s from its
# start to zenoh (host load 13); beside the simulator's start, more than 400 s. Bench.wait_ready then
# raises the crawler stand-in to SCHED_FIFO 70 (harness.testbench.SIM_PRIORITY), above the service's
# loop (50) and threads (40), as its own microcontroller would be; not before, as at real-time
# priority its minutes of imports starved the service's.
STARTUP_S = 900.0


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
