"""`vtrack watch`: a vehicle's live telemetry in the terminal, redrawn in place.

On a terminal the block is redrawn over itself (ANSI cursor movement) at most `--rate` times a second;
with --once, --count N or when the output is not a terminal, each sample is printed as its own block
(scripts and tests read that).
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import time
from typing import Any, TextIO

from harness.errors import EXIT_OK, EXIT_UNREACHABLE, CliError
from station.ground import (
    Ground,
    add_network_options,
    check_vehicle_id,
    decode_json,
    positive_float,
    vehicle_key,
)


def add_parser(subparsers: Any) -> None:
    """Register `vtrack watch`."""
    parser = subparsers.add_parser("watch", help="live telemetry of a vehicle, refreshed in place",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    count = parser.add_mutually_exclusive_group()
    count.add_argument("--once", action="store_const", const=1, dest="count",
                       help="print one telemetry sample and exit")
    count.add_argument("--count", type=int, metavar="N", help="print N telemetry samples and exit")
    parser.add_argument("--rate", type=positive_float, default=10.0, metavar="HZ",
                        help="redraw at most this often on a terminal (default: 10)")
    add_network_options(parser)
    parser.set_defaults(func=run)


def _num(value: Any, fmt: str, scale: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "-"
    return format(value * scale, fmt)


def _get(data: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(data, dict):
            return None
        data = data.get(key)
    return data


def render(vehicle: str, t: dict[str, Any]) -> list[str]:
    """The lines of one telemetry sample (missing fields shown as '-')."""
    deg = 180.0 / math.pi
    progress = _num(t.get("progress"), "5.1f", 100.0)
    lines = [
        f"{vehicle}  {t.get('state', '?')}  trajectory {t.get('trajectory_id') or '-'}  "
        f"progress {progress} %  t {_num(t.get('t'), '.2f')} s",
        f"pose      x {_num(t.get('x'), '+.3f')} m  y {_num(t.get('y'), '+.3f')} m  "
        f"theta {_num(t.get('theta'), '+.1f', deg)} deg",
        f"velocity  v_ox {_num(t.get('v_ox'), '+.3f')} m/s  v_oy {_num(t.get('v_oy'), '+.3f')} m/s  "
        f"omega {_num(t.get('omega'), '+.3f')} rad/s",
        f"error     x {_num(_get(t, 'error', 'x'), '+.1f', 100.0)} cm  "
        f"y {_num(_get(t, 'error', 'y'), '+.1f', 100.0)} cm  "
        f"theta {_num(_get(t, 'error', 'theta'), '+.1f', deg)} deg",
    ]
    for kind in ("measured", "predicted"):
        lines.append(
            f"virtual   {kind:9s} x {_num(_get(t, 'virtual', kind, 'x'), '+.3f')} m  "
            f"y {_num(_get(t, 'virtual', kind, 'y'), '+.3f')} m  "
            f"tread {_num(_get(t, 'virtual', kind, 'tread'), '.3f')} m")
    lines += [
        f"belts     cmd L {_num(_get(t, 'cmd', 'left'), '+.3f')} "
        f"R {_num(_get(t, 'cmd', 'right'), '+.3f')} m/s {_get(t, 'cmd', 'mode') or ''}  "
        f"speed L {_num(_get(t, 'belt', 'left'), '+.3f')} "
        f"R {_num(_get(t, 'belt', 'right'), '+.3f')} m/s",
        f"loop      jitter p99 {_num(_get(t, 'loop', 'period_jitter_ms_p99'), '.2f')} ms  "
        f"latency {_num(_get(t, 'loop', 'latency_ms'), '.2f')} ms  "
        f"overruns {_num(_get(t, 'loop', 'overruns'), '.0f')}",
    ]
    if t.get("reason"):
        lines.append(f"reason    {t['reason']}")
    return lines


class Screen:
    """Draws blocks of lines: over the previous one on a terminal, one after another otherwise."""

    def __init__(self, out: TextIO, in_place: bool) -> None:
        self._out = out
        self._in_place = in_place
        self._height = 0

    def draw(self, lines: list[str]) -> None:
        """Show one block."""
        if self._in_place:
            if self._height:
                self._out.write(f"\x1b[{self._height}F")  # to the first line of the previous block
            self._out.write("".join(f"{line}\x1b[K\n" for line in lines) + "\x1b[J")
            self._height = len(lines)
        else:
            self._out.write("\n".join(lines) + "\n\n")
        self._out.flush()


def run(args: argparse.Namespace) -> int:
    """Show telemetry until interrupted, or for --once / --count N samples."""
    vehicle = check_vehicle_id(args.vehicle)
    if args.count is not None and args.count < 1:
        raise CliError(f"--count must be >= 1, got {args.count}")
    key = vehicle_key(vehicle, "telemetry")
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    screen = Screen(sys.stdout, in_place=args.count is None and sys.stdout.isatty())
    shown = 0
    next_draw = 0.0
    with Ground.from_args(args) as ground:
        ground.subscribe(key, inbox)
        while args.count is None or shown < args.count:
            try:
                item = inbox.get(timeout=args.timeout)
            except queue.Empty:
                raise ground.no_answer(vehicle, key) if shown == 0 else CliError(
                    f"telemetry from {vehicle} stopped for {args.timeout:g} s", EXIT_UNREACHABLE) from None
            if args.count is None:  # live view: draw the newest sample, at most --rate times a second
                while not inbox.empty():
                    item = inbox.get_nowait()
                now = time.monotonic()
                if now < next_draw:
                    continue
                next_draw = now + 1.0 / args.rate
            screen.draw(render(vehicle, decode_json(item[1], key)))
            shown += 1
    return EXIT_OK
