"""The host end of the guest's USB-CAN adapter (tools/vm.py CrawlerLine), without QEMU: a TCP server in
QEMU's place reads what vtrack-sim sends through python-can's slcan interface once the guest asks for
it, and every frame of the Lawicel ASCII stream decodes against the DBC with valid counters and CRC."""

from __future__ import annotations

import socket
import time
from pathlib import Path

from firmware_protocol.buscheck import BusCheck
from firmware_protocol.codec import MESSAGE_IDS, RATES_HZ
from firmware_protocol.messages import BridgeHeartbeat, MotorCommand
from tests.test_fw_core import load_tool

vm = load_tool("vm")


def _frames(stream: bytes) -> list[tuple[int, bytes]]:
    """Standard data frames ("tIIILDD..\\r") of an slcan stream (the first, maybe cut, line dropped)."""
    frames = []
    for line in stream.split(b"\r")[1:-1]:
        if line[:1] == b"t" and len(line) >= 5:
            length = int(line[4:5])
            frames.append((int(line[1:4], 16), bytes.fromhex(line[5:5 + 2 * length].decode())))
    return frames


def _every_message(stream: bytes) -> bool:
    """Three frames at least of each message the crawler sends."""
    ids = [can_id for can_id, _ in _frames(stream)]
    return all(ids.count(MESSAGE_IDS[m]) >= 3 for m in RATES_HZ if m not in (MotorCommand, BridgeHeartbeat))


def test_the_crawler_starts_on_request_and_speaks_slcan_at_the_dbc_rates(tmp_path: Path) -> None:
    line = vm.CrawlerLine(tmp_path)
    with socket.create_server(("127.0.0.1", line.port)) as server:
        server.settimeout(60.0)
        line.start()
        try:
            (line.dir / "request").touch()  # the guest's adapter is plugged in
            conn, _ = server.accept()
            with conn:
                conn.settimeout(30.0)
                stream, start = b"", time.monotonic()
                while not _every_message(stream):  # or recv's timeout
                    stream += conn.recv(65536)
                elapsed = time.monotonic() - start
        finally:
            line.stop()
    assert line.sim is not None and line.sim.returncode is not None, "stopped with the guest"
    assert b"O\r" in stream[:64], "python-can opens the adapter's channel"
    frames = _frames(stream)
    check = BusCheck()
    for can_id, data in frames:
        check.observe(can_id, data, extended=False, remote=False)
    report = check.report(elapsed)
    print(f"\n{len(frames)} frames in {elapsed:.1f} s: "
          f"{ {name: m['count'] for name, m in report['messages'].items()} }")
    assert report["unknown_ids"] == {}
    for name, m in report["messages"].items():
        assert (m["crc_errors"], m["out_of_range"], m["bad_length"]) == (0, 0, 0), (name, m)
        assert (m["counter_repeats"], m["counter_skips"]) == (0, 0), (name, m)
    assert (tmp_path / "crawler" / "truth.csv").stat().st_size > 0
