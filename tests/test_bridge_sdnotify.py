"""sd_notify against real AF_UNIX datagram sockets created here (a path and an abstract '@' name)."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.sdnotify import Notifier, watchdog_interval_s


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    address = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    yield address, sock
    sock.close()


def test_messages_arrive_as_datagrams(path_socket: tuple[str, socket.socket]) -> None:
    address, sock = path_socket
    notifier = Notifier(address)
    assert notifier.enabled
    assert notifier.ready("IDLE")
    assert sock.recv(4096) == b"READY=1\nSTATUS=IDLE"
    assert notifier.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert notifier.status("TRACKING")
    assert sock.recv(4096) == b"STATUS=TRACKING"
    assert notifier.status("TRACKING"), "an unchanged status is not resent"
    notifier.stopping("stopping: braking")
    assert sock.recv(4096) == b"STOPPING=1\nSTATUS=stopping: braking"
    notifier.close()


def test_abstract_socket_address() -> None:
    name = f"vtrack-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        notifier = Notifier("@" + name)
        assert notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        notifier.close()
    finally:
        sock.close()


def test_without_a_service_manager_everything_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    assert not notifier.enabled and not notifier.ready("IDLE") and not notifier.watchdog()


def test_a_manager_that_does_not_read_never_blocks_the_sender(path_socket: tuple[str, socket.socket]) -> None:
    address, _ = path_socket  # nobody reads: the queue (net.unix.max_dgram_qlen) fills up
    notifier = Notifier(address)
    results = [notifier.watchdog() for _ in range(2000)]
    assert results[0] and not results[-1] and notifier.dropped > 0
    notifier.close()


def test_vanished_socket_is_survived(tmp_path: Path) -> None:
    notifier = Notifier(str(tmp_path / "gone.sock"))
    assert notifier.watchdog() is False


def test_watchdog_interval_is_half_of_watchdog_usec() -> None:
    pid = str(os.getpid())
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": pid}) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval_s({}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "soon"}) is None
