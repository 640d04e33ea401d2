"""A passive check of bus traffic against the contract: what `vtrack doctor` judges, with no I/O.

Feed every received frame to `BusCheck.observe` (its ID, data and flags); `report(duration)` gives,
per DBC message, the frames seen and their rate against GenMsgCycleTime, CRC failures, counter repeats
and skips, out-of-range values, wrong lengths, a second sender, plus unknown IDs and the crawler's
state and fault bits, and the list of problems (one line each, naming the message).

A second sender of the same message shows as two interleaved counter sequences: each frame continues
(+1 modulo 16) one of two tracked sequences, and consecutive frames keep switching between them. One
sender that loses a frame starts a new sequence once and stays on it, so it never alternates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from firmware_protocol.codec import (
    COUNTER_MODULO,
    DATABASE,
    HAS_COUNTER,
    MESSAGE_IDS,
    RATES_HZ,
    BadLength,
    CrcMismatch,
    FrameError,
    OutOfRange,
    decode,
)
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    CrawlerFault,
    CrawlerState,
    CrawlerStatus,
    Message,
)

RATE_TOLERANCE = 0.2
"""A crawler message is healthy within +-20 % of its GenMsgCycleTime rate."""
SECOND_SENDER_MIN_SWITCHES = 5
SECOND_SENDER_MIN_FRACTION = 0.2
"""Switches between two counter sequences that make a second sender (this many, and this share of frames)."""

CRAWLER_MESSAGES: tuple[type[Message], ...] = tuple(
    cls for cls in MESSAGE_IDS if "Crawler" in DATABASE.get_message_by_frame_id(MESSAGE_IDS[cls]).senders)
"""The messages the crawler must send (DBC sender Crawler), in CAN ID order."""


@dataclass
class CounterSequences:
    """Two counter sequences of one message and which of them the previous frame continued.

    A frame that continues neither is a repeat (the previous frame's counter again: counted, nothing
    moves) or a skip (it opens a sequence in place of the one the previous frame did not continue, and
    ends the `run`). `switches` counts every switch between the two (the doctor judges it against the
    window's frames); `run` counts those since the last skip (the service, which watches for ever,
    judges that).
    """

    last: list[int] = field(default_factory=list)  # last counter of each sequence (at most 2)
    previous: int | None = None  # index of the sequence the previous frame continued
    switches: int = 0
    run: int = 0
    repeats: int = 0
    skips: int = 0

    def add(self, counter: int) -> None:
        order = range(len(self.last)) if self.previous in (None, 0) else (1, 0)
        for i in order:  # the sequence the previous frame continued first
            if counter == (self.last[i] + 1) % COUNTER_MODULO:
                self.last[i] = counter
                if self.previous is not None and i != self.previous:
                    self.switches += 1
                    self.run += 1
                self.previous = i
                return
        if self.previous is not None and counter == self.last[self.previous]:
            self.repeats += 1
            if len(self.last) == 1:  # or a second sender in phase with the first (0, 0, 1, 1, ...)
                self.last.append(counter)
            return
        if self.last:
            self.skips += 1
            self.run = 0
        if len(self.last) < 2:
            self.last.append(counter)
            self.previous = len(self.last) - 1
        else:  # replace the sequence the previous frame did not continue
            self.previous = 1 - (self.previous or 0)
            self.last[self.previous] = counter


@dataclass
class _Stats:
    count: int = 0
    crc_errors: int = 0
    out_of_range: int = 0
    bad_length: int = 0
    counters: CounterSequences = field(default_factory=CounterSequences)


class BusCheck:
    """Accumulates the traffic of one observation window (no clock: times are given)."""

    def __init__(self) -> None:
        self._stats: dict[type[Message], _Stats] = {cls: _Stats() for cls in MESSAGE_IDS}
        self._by_id = {can_id: cls for cls, can_id in MESSAGE_IDS.items()}
        self.unknown_ids: dict[str, int] = {}
        self.status: CrawlerStatus | None = None

    def observe(self, can_id: int, data: bytes | bytearray, *, extended: bool = False,
                remote: bool = False) -> None:
        """One received data frame (error frames are the interface's business, not the contract's)."""
        cls = None if extended else self._by_id.get(can_id)
        if cls is None or remote:
            key = f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"
            self.unknown_ids[key] = self.unknown_ids.get(key, 0) + 1
            return
        stats = self._stats[cls]
        stats.count += 1
        try:
            decoded = decode(can_id, data)
        except CrcMismatch:
            stats.crc_errors += 1
            return
        except OutOfRange:
            stats.out_of_range += 1
            return
        except BadLength:
            stats.bad_length += 1
            return
        except FrameError:  # pragma: no cover - every FrameError of a known ID is one of the above
            return
        if decoded.counter is not None:
            stats.counters.add(decoded.counter)
        if isinstance(decoded.message, CrawlerStatus):
            self.status = decoded.message

    def report(self, duration_s: float) -> dict[str, Any]:
        """The doctor's JSON report of the window (see docs/bring-up.md); `problems` empty when healthy."""
        problems: list[str] = []
        messages: dict[str, dict[str, Any]] = {}
        crawler_frames = sum(self._stats[cls].count for cls in CRAWLER_MESSAGES)
        if crawler_frames == 0:
            problems.append(f"no frames from the crawler in {duration_s:g} s")
        for cls, stats in self._stats.items():
            name = cls.__name__
            expected = RATES_HZ[cls]
            rate = stats.count / duration_s if duration_s > 0 else 0.0
            c = stats.counters
            second = (cls in HAS_COUNTER and c.switches >= SECOND_SENDER_MIN_SWITCHES
                      and c.switches >= SECOND_SENDER_MIN_FRACTION * stats.count)
            messages[name] = {
                "count": stats.count, "rate_hz": round(rate, 3), "expected_hz": expected,
                "crc_errors": stats.crc_errors, "counter_repeats": c.repeats, "counter_skips": c.skips,
                "out_of_range": stats.out_of_range, "bad_length": stats.bad_length,
                "second_sender": second,
            }
            if cls in CRAWLER_MESSAGES and crawler_frames:
                if stats.count == 0:
                    problems.append(f"{name}: no frames in {duration_s:g} s (expected {expected:g} Hz)")
                elif abs(rate - expected) > RATE_TOLERANCE * expected:
                    problems.append(f"{name}: rate {rate:.1f} Hz, expected {expected:g} Hz "
                                    f"+-{RATE_TOLERANCE:.0%}")
            for count, what in ((stats.crc_errors, "CRC failures"),
                                (stats.out_of_range, "out-of-range values"),
                                (stats.bad_length, "frames of the wrong length"),
                                (c.repeats, "repeated counters"), (c.skips, "skipped counters")):
                if count and not (second and what.endswith("counters")):
                    problems.append(f"{name}: {count} {what}")
            if second:
                problems.append(f"{name}: a second sender (two interleaved counter sequences, "
                                f"{c.switches} switches)")
        for key, count in self.unknown_ids.items():
            problems.append(f"unknown CAN id {key}: {count} frames")
        crawler = None
        if self.status is not None:
            status = self.status
            faults = [f.name for f in CrawlerFault if status.faults & f]
            crawler = {"state": status.state.name, "faults": faults,
                       "battery_voltage": status.battery_voltage,
                       "rejected_commands": status.rejected_commands,
                       "protocol_version": status.protocol_version}
            if status.state in (CrawlerState.FAULT, CrawlerState.ESTOP):
                problems.append(f"CrawlerStatus: the crawler is in {status.state.name}")
            if faults:
                problems.append(f"CrawlerStatus: fault bits {'|'.join(faults)}")
            if status.protocol_version != PROTOCOL_VERSION:
                problems.append(f"CrawlerStatus: protocol version {status.protocol_version}, this vtrack "
                                f"speaks {PROTOCOL_VERSION}")
        return {"duration_s": duration_s, "messages": messages, "unknown_ids": dict(self.unknown_ids),
                "crawler": crawler, "problems": problems}
