"""Worst-case bus load: the frame bound against really stuffed frames, and docs/protocol.md's figures."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_protocol import codec
from firmware_protocol.busload import bus_load, frame_bits_worst_case, markdown_table
from firmware_protocol.messages import ImuGyro, MotorCommand

REPO = Path(__file__).resolve().parent.parent
DB = cantools.database.load_file(REPO / "firmware_protocol" / "crawler.dbc")


def _crc15(bits: list[int]) -> list[int]:
    """CAN's CRC-15 (polynomial 0x4599) of a bit sequence, as 15 bits MSB first."""
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return _bits(crc, 15)


def _bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _stuffed_frame_bits(can_id: int, data: bytes) -> int:
    """Bits on the wire of a real classic 11-bit data frame, stuffed as ISO 11898-1 says, plus IFS."""
    head = [0, *_bits(can_id, 11), 0, 0, 0, *_bits(len(data), 4)]  # SOF, ID, RTR, IDE, r0, DLC
    for byte in data:
        head += _bits(byte, 8)
    stuffable = head + _crc15(head)
    stuff_bits, run_value, run_length = 0, None, 0
    for bit in stuffable:
        if bit == run_value:
            run_length += 1
        else:
            run_value, run_length = bit, 1
        if run_length == 5:  # a stuff bit of the opposite value, which starts the next run
            stuff_bits += 1
            run_value, run_length = 1 - bit, 1
    return len(stuffable) + stuff_bits + 1 + 2 + 7 + 3  # CRC delimiter, ACK, EOF, interframe space


def test_worst_case_is_the_published_closed_form() -> None:
    """Davis et al. (2007): an 11-bit frame of n bytes takes at most 55 + 10 n bit times with IFS."""
    assert [frame_bits_worst_case(n) for n in range(9)] == [55 + 10 * n for n in range(9)]


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_no_real_frame_exceeds_the_worst_case(can_id: int, data: bytes) -> None:
    actual = _stuffed_frame_bits(can_id, data)
    assert 47 + 8 * len(data) <= actual <= frame_bits_worst_case(len(data))


def test_stuffing_adds_bits_to_a_frame_of_zeros() -> None:
    assert _stuffed_frame_bits(0x000, bytes(8)) > 47 + 64


@pytest.mark.parametrize("dlc", [-1, 9, 2.0])
def test_frame_length_refuses_impossible_dlc(dlc: object) -> None:
    with pytest.raises(codec.ProtocolError, match=r"0\.\.8"):
        frame_bits_worst_case(dlc)  # type: ignore[arg-type]


def test_default_load_is_every_message_at_its_contract_rate() -> None:
    load = bus_load(500e3)
    expected = {cls: codec.RATES_HZ[cls] * (55 + 10 * DB.get_message_by_frame_id(can_id).length)
                for cls, can_id in codec.MESSAGE_IDS.items()}
    assert load.per_message == pytest.approx(expected)
    assert load.total_bits_per_s == pytest.approx(sum(expected.values()))
    assert load.fraction == pytest.approx(sum(expected.values()) / 500e3)
    assert load.frames_per_s == pytest.approx(sum(codec.RATES_HZ.values()))
    assert bus_load(1e6).fraction == pytest.approx(load.fraction / 2)
    assert load.fraction < 0.3  # room for retransmissions and other traffic at 500 kbit/s


def test_rates_replace_the_nominal_table() -> None:
    load = bus_load(1e6, {MotorCommand: 250.0, ImuGyro: 0.0})
    assert [m.name for m in load.messages] == ["MotorCommand", "ImuGyro"]
    assert load.total_bits_per_s == 250.0 * frame_bits_worst_case(6)


@pytest.mark.parametrize("bitrate", [0.0, -1.0, math.inf, math.nan, "500k"])
def test_bad_bitrate_is_refused(bitrate: object) -> None:
    with pytest.raises(codec.ProtocolError, match="bitrate"):
        bus_load(bitrate)  # type: ignore[arg-type]


def test_bad_rates_are_refused() -> None:
    with pytest.raises(codec.ProtocolError, match="MotorCommand"):
        bus_load(1e6, {MotorCommand: -1.0})
    with pytest.raises(TypeError):
        bus_load(1e6, {int: 1.0})  # type: ignore[dict-item]


def test_protocol_document_shows_the_computed_bus_load() -> None:
    document = (REPO / "docs" / "protocol.md").read_text()
    assert markdown_table((500e3, 1e6)) in document
