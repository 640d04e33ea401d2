"""Fixtures of the tests that run inside the guest (tools/vm.py boots it; tests/test_vm.py collects the
results): SocketCAN interfaces made and removed with iproute2, as root."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator

import pytest

if os.environ.get("VTRACK_IN_GUEST") != "1":
    pytest.skip("guest tests run inside the VM (tests/test_vm.py boots it)", allow_module_level=True)


def ip(*args: str) -> None:
    """iproute2's ip, failing with its message."""
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def ifindex(name: str) -> int:
    """The kernel's index of a network interface."""
    with open(f"/sys/class/net/{name}/ifindex") as f:
        return int(f.read())


@pytest.fixture
def vcan0() -> Iterator[str]:
    """A fresh vcan0, up; deleted afterwards."""
    subprocess.run(["ip", "link", "delete", "vcan0"], capture_output=True, check=False)
    ip("link", "add", "dev", "vcan0", "type", "vcan")
    ip("link", "set", "vcan0", "up")
    yield "vcan0"
    subprocess.run(["ip", "link", "delete", "vcan0"], capture_output=True, check=False)
