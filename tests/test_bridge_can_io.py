"""The service's CAN side on real python-can buses: stamping, draining, bus errors and reopening, logs."""

from __future__ import annotations

import dataclasses
import errno
import json
import logging
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from bridge.can_io import CanIO, CanLog, CanOpenError, failure_cause, open_bus
from bridge.config import default_config
from harness.testbench import GROUP, free_udp_port


def _wait_for(condition: Callable[[], bool], timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def _drain(io: CanIO, n: int, timeout: float = 5.0) -> list[tuple[float, can.Message]]:
    """Drain until n frames have arrived (or the timeout)."""
    frames: list[tuple[float, can.Message]] = []
    _wait_for(lambda: len(frames.__iadd__(io.drain())) >= n, timeout)
    return frames


def _frame(can_id: int, data: bytes = b"\x01\x02") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_bus_comes_from_python_cans_own_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    channel = f"vtrack-env-{uuid.uuid4().hex}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": true}')
    bus = open_bus(default_config().can)
    try:
        assert bus.channel_info.endswith(channel) or channel in bus.channel_info
        bus.send(_frame(0x123))
        assert bus.recv(1.0) is not None, "CAN_CONFIG's receive_own_messages reached the bus"
    finally:
        bus.shutdown()


def test_unknown_interface_is_a_one_line_error() -> None:
    bad = dataclasses.replace(default_config().can, interface="nosuchbus")
    with pytest.raises(CanOpenError, match="cannot open the CAN bus"):
        open_bus(bad)


def test_frames_are_stamped_with_the_loop_clock_and_drained_in_order() -> None:
    channel = f"vtrack-io-{uuid.uuid4().hex}"
    clock_base = time.monotonic()
    io = CanIO(default_config().can, clock=lambda: time.monotonic() - clock_base,
               bus_factory=lambda: can.Bus(interface="virtual", channel=channel))
    crawler = can.Bus(interface="virtual", channel=channel)
    try:
        io.start()
        before = time.monotonic() - clock_base
        for k in range(20):
            crawler.send(_frame(0x200 + k))
        frames = _drain(io, 20)
        after = time.monotonic() - clock_base
        assert [m.arbitration_id for _, m in frames] == [0x200 + k for k in range(20)]
        stamps = [t for t, _ in frames]
        assert stamps == sorted(stamps) and before <= stamps[0] and stamps[-1] <= after
        assert io.drain() == []
        assert io.send([_frame(0x100)]) == 1
        assert crawler.recv(1.0).arbitration_id == 0x100
    finally:
        io.stop()
        crawler.shutdown()


def test_frames_keep_the_bus_receive_time_and_bogus_timestamps_fall_back_to_receipt() -> None:
    channel = f"vtrack-stamp-{uuid.uuid4().hex}"
    clock_base = time.monotonic()
    io = CanIO(default_config().can, clock=lambda: time.monotonic() - clock_base,
               bus_factory=lambda: can.Bus(interface="virtual", channel=channel))
    crawler = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        io.start()
        sent_wall = time.time() - 0.3  # as if the kernel had received it 0.3 s ago
        for can_id, stamp in ((0x200, sent_wall), (0x201, 0.0)):
            crawler.send(can.Message(arbitration_id=can_id, data=b"\x01", is_extended_id=False,
                                     timestamp=stamp))
        (t_kernel, _), (t_bogus, _) = _drain(io, 2)
        now = time.monotonic() - clock_base
        assert now - 0.3 - 0.05 < t_kernel < now - 0.3 + 0.05, "the bus's receive time, on the loop clock"
        assert now - 0.05 < t_bogus <= now, "a timestamp from 1970 is replaced by the time of receipt"
    finally:
        io.stop()
        crawler.shutdown()


def test_bus_error_is_reported_and_the_bus_reopened_with_backoff() -> None:
    channel = f"vtrack-err-{uuid.uuid4().hex}"
    opened: list[can.BusABC] = []

    def factory() -> can.BusABC:
        opened.append(can.Bus(interface="virtual", channel=channel))
        return opened[-1]

    config = default_config().can
    io = CanIO(config, bus_factory=factory)
    crawler = can.Bus(interface="virtual", channel=channel)
    try:
        io.start()
        assert io.healthy
        opened[0].shutdown()  # the interface dies under the notifier: recv raises CanOperationError
        assert _wait_for(lambda: not io.healthy), "the failure is noticed"
        assert io.errors == 1 and "CanOperationError" in (io.last_error or "")
        assert io.send([_frame(0x100)]) == 0 and io.tx_failed == 1, "nothing is sent on a dead bus"
        assert _wait_for(lambda: io.healthy), "the bus is reopened"
        assert io.reopens == 1 and len(opened) == 2
        crawler.send(_frame(0x210))
        assert [m.arbitration_id for _, m in _drain(io, 1)] == [0x210]
        assert io.send([_frame(0x100)]) == 1
    finally:
        io.stop()
        crawler.shutdown()


def test_a_fault_episode_is_counted_and_logged_once_across_its_reopen_attempts(
        caplog: pytest.LogCaptureFixture) -> None:
    """An adapter unplugged for a while (issue 21): the bus fails, cannot be opened twice, opens but fails
    again, then works. One ERROR, one episode, no warning per attempt; the next fault is a new episode."""
    channel = f"vtrack-episode-{uuid.uuid4().hex}"
    opened: list[can.BusABC] = []
    refusals = [2]

    def factory() -> can.BusABC:
        if refusals[0] > 0:
            refusals[0] -= 1
            raise CanOpenError("cannot open the CAN bus (channel vcan0): [Errno 19] No such device")
        opened.append(can.Bus(interface="virtual", channel=channel))
        return opened[-1]

    config = dataclasses.replace(default_config().can, reopen_min_s=0.01, reopen_max_s=0.04)
    refusals[0] = 0
    io = CanIO(config, bus_factory=factory)
    caplog.set_level(logging.DEBUG, logger="bridge.can_io")
    try:
        io.start()
        refusals[0] = 2
        opened[0].shutdown()  # the interface goes: recv fails, the first two reopen attempts are refused
        assert _wait_for(lambda: len(opened) == 2)
        opened[1].shutdown()  # reopened but failing still (an interface that is down): the same episode
        assert _wait_for(lambda: len(opened) == 3 and io.healthy)
        assert io.send([_frame(0x100)]) == 1, "the bus works again: the episode ends"
        assert io.errors == 1 and io.reopens == 2
        opened[2].shutdown()
        assert _wait_for(lambda: io.errors == 2), "a fault after the bus worked is a new episode"
    finally:
        io.stop()
    errors = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.levelname for r in errors] == ["ERROR", "ERROR"], [r.getMessage() for r in errors]
    assert all(r.exc_info is None for r in caplog.records), "no traceback"
    assert any("CAN bus working again after" in r.getMessage() for r in caplog.records)


def test_failure_causes_name_the_interface_from_the_errno() -> None:
    down = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
    assert failure_cause(down, "can0").startswith("CAN interface can0 is down (")
    gone = can.CanOperationError("Failed to transmit: No such device or address", errno.ENXIO)
    assert failure_cause(gone, "can0").startswith("CAN interface can0 is gone (adapter unplugged?)")
    full = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
    assert failure_cause(full, "can0").startswith("CAN transmit queue of can0 is full")
    assert failure_cause(can.CanOperationError("Transmit buffer full"), "can0").startswith(
        "CAN transmit queue of can0 is full")
    assert failure_cause(can.CanOperationError("odd"), "can0") == "CanOperationError: odd"


def test_bus_off_error_frame_triggers_a_reopen() -> None:
    channel = f"vtrack-busoff-{uuid.uuid4().hex}"
    io = CanIO(default_config().can, bus_factory=lambda: can.Bus(interface="virtual", channel=channel))
    crawler = can.Bus(interface="virtual", channel=channel)
    try:
        io.start()
        crawler.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
        assert _wait_for(lambda: io.errors == 1)
        assert io.error_frames == 1 and io.last_error == "bus-off error frame"
        assert _wait_for(lambda: io.healthy and io.reopens == 1)
    finally:
        io.stop()
        crawler.shutdown()


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_can_log_records_both_directions(tmp_path: Path, suffix: str) -> None:
    # BLF stores a numeric channel that python-can takes from trailing digits of the channel name
    # (as in "can0"): a name ending in a long hex number would not fit its 16 bits.
    channel = f"vtrack-log-{uuid.uuid4().hex}-bus"
    path = tmp_path / f"traffic{suffix}"
    can_log = CanLog(path)
    io = CanIO(default_config().can, bus_factory=lambda: can.Bus(interface="virtual", channel=channel),
               can_log=can_log)
    crawler = can.Bus(interface="virtual", channel=channel)
    try:
        io.start()
        heard = time.time()
        crawler.send(_frame(0x200, b"\x10\x20"))
        assert len(_drain(io, 1)) == 1
        while time.time() < heard + 0.02:  # a gap the log must show
            time.sleep(0.005)
        # stamped as the loop stamps its frames: its own clock, seconds since the service started
        io.send([can.Message(arbitration_id=0x100, data=b"\x30\x40", is_extended_id=False, timestamp=12.5)])
        sent = time.time()
    finally:
        io.stop()
        crawler.shutdown()
        can_log.close()
    received, tx = can.LogReader(path)
    assert [(m.arbitration_id, bytes(m.data)) for m in (received, tx)] == [(0x200, b"\x10\x20"),
                                                                           (0x100, b"\x30\x40")]
    # on the received frames' (wall) clock, as it went out (.asc: relative times; 1 us resolution)
    assert 0.0 < tx.timestamp - received.timestamp <= sent - heard + 1e-5


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
@pytest.mark.parametrize("interface", ["virtual", "udp_multicast"])
def test_can_log_writes_each_frame_once_and_marks_sent_ones_tx_on_a_bus_that_echoes(
        tmp_path: Path, suffix: str, interface: str) -> None:
    """Buses that deliver our own frames back (udp_multicast always, virtual with receive_own_messages):
    the echo is recognised and not logged again; the log says which frames we sent."""
    path = tmp_path / f"traffic{suffix}"
    if interface == "virtual":
        kwargs = {"interface": "virtual", "channel": f"vtrack-echo-{uuid.uuid4().hex}-bus",
                  "receive_own_messages": True}
    else:
        kwargs = {"interface": "udp_multicast", "channel": GROUP, "port": free_udp_port(), "hop_limit": 0}
    can_log = CanLog(path)
    io = CanIO(default_config().can, bus_factory=lambda: can.Bus(**kwargs), can_log=can_log)
    crawler = can.Bus(**{k: v for k, v in kwargs.items() if k != "receive_own_messages"})
    sent = [can.Message(arbitration_id=0x100, data=bytes([k, 0x40]), is_extended_id=False,
                        timestamp=time.time()) for k in range(5)]
    try:
        io.start()
        time.sleep(0.2)  # udp_multicast: both sockets joined the group
        crawler.send(_frame(0x200, b"\x10\x20"))
        assert len(_drain(io, 1)) == 1
        for msg in sent:
            io.send([msg])
        frames = _drain(io, 5)
        assert sum(m.arbitration_id == 0x100 for _, m in frames) == 5, "the bus does echo our frames"
    finally:
        io.stop()
        crawler.shutdown()
        can_log.close()
    read = [(m.arbitration_id, bytes(m.data), m.is_rx) for m in can.LogReader(path)]
    assert read == [(0x200, b"\x10\x20", True), *((0x100, bytes([k, 0x40]), False) for k in range(5))]


def test_the_open_bus_is_described_by_its_interface_and_channel(monkeypatch: pytest.MonkeyPatch) -> None:
    port = free_udp_port()
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.setenv("CAN_CHANNEL", GROUP)
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"hop_limit": 0, "port": port}))
    io = CanIO(default_config().can)
    try:
        io.start()
        assert io.channel_info.startswith(f"interface udp_multicast, channel {GROUP}"), io.channel_info
    finally:
        io.stop()


def test_a_failing_can_log_writer_stops_the_log_with_a_reason_not_the_caller(tmp_path: Path) -> None:
    """A frame the writer cannot store (BLF's 16-bit channel number) stops the log with a warning;
    put() and close() go on working."""
    can_log = CanLog(tmp_path / "traffic.blf")
    can_log.put(can.Message(arbitration_id=0x200, data=b"\x01", is_extended_id=False, channel="bus987654"))
    can_log.close()
    assert can_log.failed is not None and "error" in can_log.failed
    can_log.put(can.Message(arbitration_id=0x200, data=b"\x01", is_extended_id=False))  # ignored, no raise


def test_can_log_refuses_unknown_formats(tmp_path: Path) -> None:
    with pytest.raises(CanOpenError, match="unknown format"):
        CanLog(tmp_path / "traffic.txt")
