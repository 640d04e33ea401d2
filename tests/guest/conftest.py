"""What the tests inside the guest share (tools/vm.py boots it; tests/test_vm.py collects the results):
SocketCAN interfaces made with iproute2 as root, the bench's settings for an emulated machine."""

from __future__ import annotations

import os
import subprocess

import pytest

from bridge.testbench import SIM_PRIORITY, TOLERANT_SENSORS_TOML

if os.environ.get("VTRACK_IN_GUEST") != "1":
    pytest.skip("guest tests run inside the VM (tests/test_vm.py boots it)", allow_module_level=True)

# The control rate of the service in the guest (see docs/bridge.md, "On a vehicle computer").
GUEST_RATE_HZ = 100.0
# How long the processes may take to come up: their first imports over 9p under TCG take a minute
# or more on a loaded host.
STARTUP_S = 400.0
# The crawler stand-in above the service's loop (50) and threads (40), as its own microcontroller would
# be: set as soon as it starts (its later threads inherit it) rather than at Bench.wait_ready.
CRAWLER_PRIORITY = SIM_PRIORITY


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
