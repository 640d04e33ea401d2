"""`vtrack export RUN.rrd --mcap OUT.mcap`: a run as one MCAP file of standard ROS 2 messages, for Foxglove,
`ros2 bag play`, rosbags and mcap (docs/recording.md, "In Foxglove and ROS 2").

The recording is read back as `vtrack review` reads it; the paths (desired, estimate, truth), the estimate
as Odometry and odom -> base_link transforms, the virtual robot (O', T' and their predicted std), the belts,
the state changes (/diagnostics) and the events (/rosout) come out in vehicle time with REP-105 frames.
--can-log FILE (the service's --can-log) adds every raw frame as can_msgs/Frame, and the IMU and the pose
fixes decoded from them. A recording that ends early (the service killed mid-run) is exported up to its
last complete message, with a warning.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from harness.errors import EXIT_ERROR, EXIT_OK, EXIT_REFUSED, CliError
from station.review import add_recording_arguments, recording_path


def add_parser(subparsers: Any) -> None:
    """Register `vtrack export`."""
    parser = subparsers.add_parser("export", help="write a run's recording as an MCAP file of ROS 2 messages",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_recording_arguments(parser, "export")
    parser.add_argument("--mcap", type=Path, required=True, metavar="OUT.mcap", help="the MCAP file to write")
    parser.add_argument("--can-log", type=Path, metavar="FILE",
                        help="merge the run's CAN log (vtrack-bridge --can-log: .log, .asc or .blf)")
    parser.add_argument("--force", action="store_true", help="replace OUT.mcap if it exists")
    parser.set_defaults(func=run)


def _warn(text: str) -> None:
    print(f"vtrack export: warning: {text}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Read the recording (and CAN log), write the MCAP file, print its topics and counts."""
    out = Path(args.mcap)
    if out.suffix.lower() != ".mcap":
        raise CliError(f"--mcap {out}: the file name must end in .mcap", EXIT_REFUSED)
    if out.exists() and not args.force:
        raise CliError(f"--mcap {out}: exists (--force replaces it)")
    if not out.parent.is_dir():
        raise CliError(f"--mcap {out}: no such directory {out.parent}")
    path = recording_path(args)

    from tqdm import tqdm

    from station.can_log import read_can_log
    from station.mcap_file import write_mcap
    from station.recording import read_recording
    from station.ros2_topics import TOPICS, can_messages, nanoseconds, recording_messages, run_messages

    recording = read_recording(path)
    assert recording.t_first is not None and recording.t_last is not None  # read_recording refuses none
    if recording.ends_early:
        _warn(f"{path} ends early (no end-of-stream marker: the service was killed, or is still writing); "
              f"exporting what was written, {recording.t_first:.2f} to {recording.t_last:.2f} s")
    streams = recording_messages(recording)
    if args.can_log is not None:
        log = read_can_log(Path(args.can_log), recording.wall_offset_s)
        for text in log.warnings:
            _warn(text)
        streams.append(can_messages(log.frames))
    metadata = {"source": str(path), "ends_early": str(recording.ends_early).lower(),
                "time": "vehicle_time: seconds since the vehicle service started",
                **{k: ",".join(map(str, v)) if isinstance(v, list) else str(v)
                   for k, v in recording.properties.items()}}
    start, end = nanoseconds(recording.t_first), nanoseconds(recording.t_last)
    bar_format = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}]"
    with tqdm(total=round(recording.t_last - recording.t_first, 1), unit="s", desc="export", file=sys.stderr,
              disable=None, bar_format=bar_format) as bar:  # disable=None: a bar on a terminal only
        def progress(t_ns: int) -> None:
            done = round((min(max(t_ns, start), end) - start) / 1e9, 1)
            if done > bar.n:
                bar.update(done - bar.n)

        try:
            counts = write_mcap(out, run_messages(streams), TOPICS, metadata, progress)
        except OSError as exc:
            raise CliError(f"--mcap {out}: cannot write: {exc}", EXIT_ERROR) from None
    print(f"{out}: {sum(counts.values())} messages on {len(counts)} topics from {path}")
    width = max(map(len, counts), default=0)
    for topic in sorted(counts):
        print(f"  {topic:<{width}}  {TOPICS[topic]:<34}  {counts[topic]}")
    return EXIT_OK
