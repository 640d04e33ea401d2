"""Screenshot a rerun recording in a headless viewer, as the engineer opening it would see it.

    .venv/bin/python tools/screenshot_recording.py RUN.rrd OUT.png [--at SECONDS] [--size WxH]

The viewer (rerun-sdk's own binary) runs headless on a free local port, opens the recording with the
blueprint saved in it, moves the time cursor to --at (default: the end) and saves the whole window.
Needs a Vulkan driver: on Debian `apt-get install mesa-vulkan-drivers` (lavapipe, software rendering).
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--at", type=float, metavar="S",
                        help="time cursor on vehicle_time (default: the end)")
    parser.add_argument("--settle", type=float, default=15.0, metavar="S",
                        help="seconds to let the viewer load and paint before the screenshot (default 15)")
    args = parser.parse_args(argv)
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    from rerun.experimental import ViewerClient

    from harness.viewer import rerun_binary

    viewer = ViewerClient.spawn(headless=True, port=_free_port(), hide_welcome_screen=True,
                                executable_path=rerun_binary())
    try:
        viewer.open(str(args.recording.resolve()))
        time.sleep(args.settle)
        if args.at is not None:
            viewer.set_time("vehicle_time", duration=args.at, play_state="paused")
        else:
            viewer.set_time("vehicle_time", play_state="paused")
        time.sleep(2.0)
        for attempt in range(1, 4):  # a software renderer on a busy machine can miss the 15 s deadline
            try:
                viewer.save_screenshot(str(args.out.resolve()))
                break
            except TimeoutError:
                if attempt == 3:
                    raise
                print(f"screenshot timed out (attempt {attempt} of 3)", file=sys.stderr)
    finally:
        viewer.quit()
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
