"""The tests of tests/guest/, run inside a Linux guest with SocketCAN (tools/vm.py): one boot for all of
them (a boot costs a minute or more under TCG), pytest inside it, each guest test reported here as a
test of its own (skipped with the reason where qemu-system-x86_64, vng or a kernel with the CAN
modules is missing)."""

from __future__ import annotations

import ast
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.test_fw_core import load_tool

pytestmark = pytest.mark.slow

vm = load_tool("vm")
GUEST = Path(__file__).resolve().parent / "guest"
# The vehicle guest's tests (systemd as PID 1, the checkout installed at /opt/vtrack): another boot.
VEHICLE = Path(__file__).resolve().parent / "guest_vehicle"


def guest_tests(path: Path) -> list[str]:
    """The test functions a guest test file defines (read without importing it)."""
    tree = ast.parse(path.read_text())
    return [node.name for node in tree.body if isinstance(node, ast.FunctionDef)
            and node.name.startswith("test_")]


def cases(directory: Path) -> list[tuple[str, str]]:
    return [(path.name, name) for path in sorted(directory.glob("test_*.py")) for name in guest_tests(path)]


CASES = cases(GUEST)
VEHICLE_CASES = cases(VEHICLE)


@dataclass
class GuestRun:
    """One guest's pytest run: its outcome per test (JUnit XML) and its output."""

    result: Any  # tools/vm.py's GuestResult
    outcomes: dict[tuple[str, str], tuple[str, str]]  # (file, test): (passed|failed|skipped, message)


def _outcomes(junit: Path) -> dict[tuple[str, str], tuple[str, str]]:
    outcomes: dict[tuple[str, str], tuple[str, str]] = {}
    if not junit.exists():
        return outcomes
    for case in ET.parse(junit).getroot().iter("testcase"):
        kind, text = "passed", ""
        for child in case:
            if child.tag in ("failure", "error", "skipped"):
                kind = "skipped" if child.tag == "skipped" else "failed"
                text = (child.get("message") or "") + "\n" + (child.text or "")
        out = case.find("system-out")
        if out is not None and out.text:
            text += "\n--- guest stdout ---\n" + out.text
        file = case.get("classname", "").rsplit(".", 1)[-1] + ".py"
        outcomes[(file, case.get("name", "").split("[")[0])] = (kind, text)
    return outcomes


def opted_out() -> str | None:
    """The guest tests run only with VTRACK_VM=1: under TCG on the project's 2-core machines the guest
    does not yet carry the service's ~700 received frames per second reliably, and the closed loop has
    not passed there (docs/bridge.md, "On a vehicle computer"); a failing guest run of 10-25 min would
    also break make test's budget."""
    if os.environ.get("VTRACK_VM") != "1":
        return ("the SocketCAN and systemd guests are opt-in (VTRACK_VM=1 make test; tools/vm.py): "
                "too slow under TCG for make test yet")
    return None


@pytest.fixture(scope="module")
def guest_run(tmp_path_factory: pytest.TempPathFactory) -> GuestRun:
    """All of tests/guest/ in one boot (skipped with the reason where no guest can boot)."""
    reason = opted_out() or vm.missing()
    if reason:
        pytest.skip(reason)
    share = tmp_path_factory.mktemp("vm")
    result = vm.pytest_in_guest(["tests/guest"], share)
    print(f"\nguest: exit {result.returncode}, {result.wall_s:.0f} s with the boot")
    return GuestRun(result, _outcomes(share / "junit.xml"))


@pytest.fixture(scope="module")
def vehicle_run(tmp_path_factory: pytest.TempPathFactory) -> GuestRun:
    """All of tests/guest_vehicle/ in one boot of the vehicle guest (its image built first when the
    cache has none for these inputs; skipped with the reason where it cannot boot)."""
    reason = opted_out() or vm.vehicle_missing()
    if reason:
        pytest.skip(reason)
    share = tmp_path_factory.mktemp("vehicle")
    result = vm.pytest_in_guest(["tests/guest_vehicle"], share, vehicle=True)
    print(f"\nvehicle guest: exit {result.returncode}, {result.wall_s:.0f} s with the boot")
    return GuestRun(result, _outcomes(share / "junit.xml"))


@pytest.mark.timeout(3 * vm.GUEST_TEST_TIMEOUT_S + vm.BOOT_TIMEOUT_S)  # the first one boots the guest
@pytest.mark.parametrize(("file", "name"), CASES, ids=[f"{f.removesuffix('.py')}::{n}" for f, n in CASES])
def test_guest(file: str, name: str, guest_run: GuestRun) -> None:
    judge(guest_run, file, name)


# The first one builds the vehicle image (minutes, once per inputs) and boots the guest.
@pytest.mark.timeout(3 * vm.GUEST_TEST_TIMEOUT_S + vm.BOOT_TIMEOUT_S + vm.VEHICLE_BUILD_TIMEOUT_S)
@pytest.mark.parametrize(("file", "name"), VEHICLE_CASES,
                         ids=[f"{f.removesuffix('.py')}::{n}" for f, n in VEHICLE_CASES])
def test_vehicle(file: str, name: str, vehicle_run: GuestRun) -> None:
    judge(vehicle_run, file, name)


def judge(guest_run: GuestRun, file: str, name: str) -> None:
    """A guest test's outcome as this test's."""
    if (file, name) not in guest_run.outcomes:
        pytest.fail(f"{file}::{name} did not run in the guest (exit {guest_run.result.returncode}):\n"
                    f"{guest_run.result.output[-6000:]}")
    kind, text = guest_run.outcomes[(file, name)]
    if kind == "skipped":
        pytest.skip(f"in the guest: {text.strip().splitlines()[0] if text.strip() else 'skipped'}")
    print(text)
    assert kind == "passed", f"{file}::{name} failed in the guest:\n{text[-8000:]}"
