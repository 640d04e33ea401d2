"""Encode/decode cost per frame: the codec's fast path against cantools (the baseline), in one run.

The frame mix is one message of each type weighted by its contract rate (what the simulator and
the vehicle service see). Prints microseconds per frame; run with the venv's python:
    .venv/bin/python tools/bench_codec.py
"""

from __future__ import annotations

import argparse
import dataclasses
import timeit
import typing

from firmware_protocol import codec
from firmware_protocol.messages import (
    BridgeHeartbeat,
    BridgeState,
    CrawlerState,
    CrawlerStatus,
    ImuAccel,
    ImuGyro,
    Message,
    Mode,
    MotorCommand,
    OdomPose,
    OdomVelocity,
    TrackPositions,
    TrackSpeeds,
)

SAMPLES: tuple[Message, ...] = (
    MotorCommand(0.512, -0.3, Mode.DRIVE),
    BridgeHeartbeat(BridgeState.TRACKING, 1),
    TrackSpeeds(0.5105, -0.2995),
    TrackPositions(123456, -654321),
    ImuGyro(0.012, -0.034, 0.456),
    ImuAccel(0.12, -0.05, 9.81),
    OdomVelocity(0.498, -0.012, 97.0),
    OdomPose(12.345, -6.789, 1.2345),
    CrawlerStatus(CrawlerState.DRIVE, 0, 24.1, 3, 1),
)


def _frame_mix() -> list[Message]:
    """Each sample repeated in proportion to its rate (per 10 ms of bus traffic)."""
    return [msg for msg in SAMPLES for _ in range(max(1, round(codec.RATES_HZ[type(msg)] / 10)))]


def _per_frame_us(func, frames: int, repeat: int) -> float:
    return min(timeit.repeat(func, number=1, repeat=repeat)) / frames * 1e6


def _signal_name(field_name: str) -> str:
    return "".join(part.capitalize() for part in field_name.split("_"))


class CantoolsCodec:
    """The baseline: the same contract done with cantools' encode/decode (dicts in and out)."""

    def __init__(self) -> None:
        self.by_type = {t: codec.DATABASE.get_message_by_frame_id(i) for t, i in codec.MESSAGE_IDS.items()}
        self.by_id = {m.frame_id: (t, m) for t, m in self.by_type.items()}
        self.fields = {t: [(f.name, _signal_name(f.name), typing.get_type_hints(t)[f.name])
                           for f in dataclasses.fields(t)] for t in self.by_type}

    def encode(self, msg: Message, counter: int) -> tuple[int, bytes]:
        message = self.by_type[type(msg)]
        values = {signal: getattr(msg, name) for name, signal, _ in self.fields[type(msg)]}
        names = message.signal_tree
        if "Counter" in names:
            values["Counter"] = counter
        if "CRC" not in names:
            return message.frame_id, message.encode(values)
        values["CRC"] = 0
        data = bytearray(message.encode(values))
        data[-1] = codec.crc8_sae_j1850(message.frame_id, data[:-1])
        return message.frame_id, bytes(data)

    def decode(self, can_id: int, data: bytes) -> tuple[Message, int | None]:
        message_type, message = self.by_id[can_id]
        if "CRC" in message.signal_tree and codec.crc8_sae_j1850(can_id, data[:-1]) != data[-1]:
            raise ValueError("CRC mismatch")
        values = message.decode(data, decode_choices=False)
        args = [convert(values[signal]) for _, signal, convert in self.fields[message_type]]
        return message_type(*args), values.get("Counter")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200, help="timing repeats (the best is kept)")
    args = parser.parse_args()

    mix = _frame_mix()
    baseline = CantoolsCodec()
    encoded = [codec.encode(msg, 5) for msg in mix]
    for msg, frame in zip(mix, encoded, strict=True):  # same bytes and values before timing anything
        assert baseline.encode(msg, 5) == frame, f"fast path and cantools disagree on {msg}"
        assert baseline.decode(*frame) == tuple(codec.decode(*frame)), f"decode disagrees on {msg}"
    db_messages = [codec.DATABASE.get_message_by_frame_id(can_id) for can_id, _ in encoded]
    signal_dicts = [m.decode(data, decode_choices=False)
                    for m, (_, data) in zip(db_messages, encoded, strict=True)]

    def fast_encode() -> None:
        for msg in mix:
            codec.encode(msg, 5)

    def fast_encode_frame() -> None:
        for msg in mix:
            codec.encode_frame(msg, 5, 1.0)

    def fast_decode() -> None:
        for can_id, data in encoded:
            codec.decode(can_id, data)

    def cantools_codec_encode() -> None:
        for msg in mix:
            baseline.encode(msg, 5)

    def cantools_codec_decode() -> None:
        for can_id, data in encoded:
            baseline.decode(can_id, data)

    def bare_cantools_encode() -> None:  # dict in, bytes out: no dataclass, counter or CRC work
        for m, values in zip(db_messages, signal_dicts, strict=True):
            m.encode(values)

    def bare_cantools_decode() -> None:  # bytes in, dict out: no CRC check, enums or dataclass
        for m, (_, data) in zip(db_messages, encoded, strict=True):
            m.decode(data, decode_choices=False)

    n, r = len(mix), args.repeat
    rows = [
        ("encode", _per_frame_us(fast_encode, n, r), _per_frame_us(cantools_codec_encode, n, r),
         _per_frame_us(bare_cantools_encode, n, r)),
        ("decode", _per_frame_us(fast_decode, n, r), _per_frame_us(cantools_codec_decode, n, r),
         _per_frame_us(bare_cantools_decode, n, r)),
    ]
    print(f"frame mix: {n} frames of {len(SAMPLES)} message types, weighted by rate; best of {r}")
    print(f"{'':8} {'fast path':>12} {'cantools codec':>15} {'speed-up':>9} {'bare cantools (dicts)':>22}")
    for name, fast, slow, bare in rows:
        print(f"{name:8} {fast:9.2f} us {slow:12.2f} us {slow / fast:8.1f}x {bare:19.2f} us")
    print(f"encode_frame (encode + can.Message): {_per_frame_us(fast_encode_frame, n, r):.2f} us")
    print(f"simulator budget: ~700 frames per simulated second at 50x real time = "
          f"{1e6 / (700 * 50):.1f} us per frame for everything (physics included)")


if __name__ == "__main__":
    main()
