"""Fixtures shared by the test modules."""

from __future__ import annotations

import os

import pytest

# tests/guest/ runs inside the VM (tools/vm.py; tests/test_vm.py boots it and reports its results).
# tests/guest_vehicle/ likewise, in the vehicle guest (systemd as PID 1).
collect_ignore = [] if os.environ.get("VTRACK_IN_GUEST") == "1" else ["guest", "guest_vehicle"]


@pytest.fixture(scope="module", params=["c", "python"])
def firmware_core(request: pytest.FixtureRequest) -> str:
    """Each firmware test runs with both cores: the C library (skipped with the reason when it is not
    built) and the Python reference (sim/firmware.py)."""
    if request.param == "c":
        from sim.firmware_c import FirmwareLibraryError, load

        try:
            load()
        except FirmwareLibraryError as exc:
            pytest.skip(f"C firmware core: {exc}")
    return request.param
