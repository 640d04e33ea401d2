"""Worst-case CAN bus load of the contract, from the DBC's frame lengths and the message rates.

Classic CAN 2.0A data frame with an 11-bit ID and n data bytes (Davis, Burns, Bril and Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised", Real-Time
Systems 35, 2007, Eq. 2):

    bits(n) = 8 n + 47 + floor((34 + 8 n - 1) / 4)

47 = 34 stuffable bits (SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, CRC 15) + 13 that are never
stuffed (CRC delimiter 1, ACK 2, EOF 7, interframe space 3); in the worst case a stuff bit follows
the first 5 equal bits and then every 4 bits of the 34 + 8 n stuffable ones. So 8 bytes take 135 bits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from firmware_protocol.codec import DATABASE, MESSAGE_IDS, RATES_HZ, ProtocolError
from firmware_protocol.messages import Message

_STUFFABLE_OVERHEAD_BITS = 34
_FIXED_TAIL_BITS = 13


def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of a classic 11-bit-ID data frame of ``dlc`` bytes, worst-case stuffing, with IFS."""
    if not isinstance(dlc, int) or not 0 <= dlc <= 8:
        raise ProtocolError(f"a classic CAN frame has 0..8 data bytes, got dlc={dlc!r}")
    stuffable = _STUFFABLE_OVERHEAD_BITS + 8 * dlc
    return stuffable + _FIXED_TAIL_BITS + (stuffable - 1) // 4


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message's share of the bus."""

    message_type: type[Message]
    can_id: int
    dlc: int
    rate_hz: float
    frame_bits: int

    @property
    def name(self) -> str:
        return self.message_type.__name__

    @property
    def bits_per_s(self) -> float:
        return self.rate_hz * self.frame_bits


@dataclass(frozen=True, slots=True)
class BusLoad:
    """The bus load of a set of messages at their rates, on a bus of ``bitrate`` bit/s."""

    bitrate: float
    messages: tuple[MessageLoad, ...]

    @property
    def per_message(self) -> dict[type[Message], float]:
        """Bits per second of each message type."""
        return {load.message_type: load.bits_per_s for load in self.messages}

    @property
    def frames_per_s(self) -> float:
        return sum(load.rate_hz for load in self.messages)

    @property
    def total_bits_per_s(self) -> float:
        return sum(load.bits_per_s for load in self.messages)

    @property
    def fraction(self) -> float:
        """Share of the bus's capacity in use, 0..1 (above 1: the bus cannot carry it)."""
        return self.total_bits_per_s / self.bitrate


def bus_load(bitrate: float, rates: Mapping[type[Message], float] | None = None) -> BusLoad:
    """Worst-case bus load at ``bitrate`` bit/s of the messages in ``rates`` (default: RATES_HZ, all)."""
    if not isinstance(bitrate, int | float) or not math.isfinite(bitrate) or bitrate <= 0:
        raise ProtocolError(f"bitrate must be a finite number of bit/s > 0, got {bitrate!r}")
    rates = RATES_HZ if rates is None else rates
    loads = []
    for message_type, rate in rates.items():
        if message_type not in MESSAGE_IDS:
            raise TypeError(f"{message_type!r} is not a message type of the crawler CAN contract")
        if not isinstance(rate, int | float) or not math.isfinite(rate) or rate < 0:
            raise ProtocolError(f"rate of {message_type.__name__} must be a finite number of Hz >= 0, "
                                f"got {rate!r}")
        can_id = MESSAGE_IDS[message_type]
        dlc = DATABASE.get_message_by_frame_id(can_id).length
        loads.append(MessageLoad(message_type, can_id, dlc, float(rate), frame_bits_worst_case(dlc)))
    return BusLoad(float(bitrate), tuple(sorted(loads, key=lambda load: load.can_id)))


def markdown_table(bitrates: Sequence[float] = (500e3, 1e6),
                   rates: Mapping[type[Message], float] | None = None) -> str:
    """The bus load as a Markdown table with one share column per bitrate (docs/protocol.md has it)."""
    loads = [bus_load(bitrate, rates) for bitrate in bitrates]
    shares = [f"share of {bitrate / 1e3:g} kbit/s" for bitrate in bitrates]
    lines = [
        "| ID | message | DLC | rate (Hz) | bits/frame (worst case) | bit/s | " + " | ".join(shares) + " |",
        "|---|---|---|---|---|---|" + "---|" * len(bitrates),
    ]
    for index, message in enumerate(loads[0].messages):
        cells = [f"0x{message.can_id:03X}", message.name, str(message.dlc), f"{message.rate_hz:g}",
                 str(message.frame_bits), f"{message.bits_per_s:.0f}"]
        cells += [f"{load.messages[index].bits_per_s / load.bitrate:.2%}" for load in loads]
        lines.append("| " + " | ".join(cells) + " |")
    first = loads[0]
    total = ["", "**total**", "", f"{first.frames_per_s:g} frames/s", "", f"{first.total_bits_per_s:.0f}"]
    total += [f"**{load.fraction:.2%}**" for load in loads]
    lines.append("| " + " | ".join(total) + " |")
    return "\n".join(lines)
