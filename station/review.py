"""`vtrack review RUN.rrd`: look at a run after the fact, in rerun, as a printed summary or as a picture.

- default: the native rerun viewer (the venv's `rerun` binary) on the recording; the blueprint the
  vehicle service saved in it sets the layout (a recording without one gets the service's layout).
- --web: rerun's web viewer served on localhost (127.0.0.1) instead; open the printed address.
- --summary: no viewer; the run's duration, states, faults and tracking errors read back from the
  recording with rerun's own reader (rerun.chunk.RrdReader), by the entity paths of the recording
  schema (docs/recording.md); for a simulated run that recorded the ground truth (`vtrack demo`), the
  true tracking error (`truth/*` against `desired/*`) and the state estimate's error (`pose/*` against
  `truth/*`).
- --png OUT.png: a run report for a bug tracker or CI (matplotlib, the `plot` extra): the paths on the
  ground map, the errors with the states shaded, the virtual robot, and the summary's figures.
- --latest [DIR]: instead of RUN.rrd, the newest recording under DIR (default ./runs).

A file that ends early (the service killed mid-run) is reviewed up to its last complete message.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import urllib.parse
from dataclasses import asdict
from pathlib import Path
from typing import Any

from harness.errors import EXIT_OK, EXIT_REFUSED, CliError
from harness.viewer import rerun_binary

DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
DEFAULT_RUNS_DIR = Path("runs")  # where `vtrack demo` writes


def add_parser(subparsers: Any) -> None:
    """Register `vtrack review`."""
    parser = subparsers.add_parser("review", help="open a run's rerun recording, or print its summary",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_recording_arguments(parser, "review")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--web", action="store_true", help="serve rerun's web viewer on 127.0.0.1")
    mode.add_argument("--summary", action="store_true", help="print the run's summary, no viewer")
    mode.add_argument("--png", type=Path, metavar="OUT.png",
                      help="write a run report picture (needs matplotlib: pip install 'vtrack[plot]')")
    parser.add_argument("--json", action="store_true", help="with --summary: print it as JSON")
    parser.add_argument("--web-port", type=int, default=DEFAULT_WEB_PORT, metavar="PORT",
                        help=f"with --web: HTTP port of the viewer (default {DEFAULT_WEB_PORT})")
    parser.add_argument("--grpc-port", type=int, default=DEFAULT_GRPC_PORT, metavar="PORT",
                        help=f"with --web: port of rerun's data server (default {DEFAULT_GRPC_PORT})")
    parser.set_defaults(func=run)


def add_recording_arguments(parser: argparse.ArgumentParser, verb: str) -> None:
    """RUN.rrd or --latest [DIR], the recording a subcommand reads (see recording_path)."""
    parser.add_argument("recording", metavar="RUN.rrd", nargs="?", type=Path,
                        help="a recording written by vtrack-bridge --log-dir or vtrack demo")
    parser.add_argument("--latest", nargs="?", type=Path, const=DEFAULT_RUNS_DIR, metavar="DIR",
                        help=f"{verb} the newest .rrd under DIR instead (default ./{DEFAULT_RUNS_DIR})")


def web_address(web_port: int, grpc_port: int) -> str:
    """The address that opens the web viewer on the served recording."""
    source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={source}"


def latest_recording(directory: Path) -> Path:
    """The most recently written .rrd under `directory` (any depth); a CliError when there is none."""
    if not directory.is_dir():
        raise CliError(f"--latest: {directory} is not a directory")
    found = [p for p in directory.rglob("*.rrd") if p.is_file()]
    if not found:
        raise CliError(f"--latest: no .rrd recording under {directory}")
    return max(found, key=lambda p: (p.stat().st_mtime, p.name))


def recording_path(args: argparse.Namespace) -> Path:
    """The recording of add_recording_arguments' options; the newest one found is said on stderr."""
    if (args.recording is None) == (args.latest is None):
        raise CliError("give either RUN.rrd or --latest [DIR]", EXIT_REFUSED)
    if args.recording is not None:
        return Path(args.recording)
    path = latest_recording(args.latest)
    print(f"vtrack {args.command}: the newest recording under {args.latest}: {path}", file=sys.stderr)
    return path


def _view(args: argparse.Namespace, path: Path, has_blueprint: bool) -> int:
    command = [rerun_binary()]
    if args.web:
        command += ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(args.web_port),
                    "--port", str(args.grpc_port)]
    elif sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                   or os.environ.get("WAYLAND_DISPLAY")):
        raise CliError("no display for the native rerun viewer (DISPLAY is not set): use --web or --summary")
    with tempfile.TemporaryDirectory(prefix="vtrack-review-") as tmp:
        command.append(str(path))
        if not has_blueprint:
            from recording.layout import APPLICATION_ID
            from recording.view import blueprint

            layout = Path(tmp) / "vtrack.rbl"
            blueprint().save(APPLICATION_ID, str(layout))
            command.append(str(layout))
        if args.web:
            print(f"rerun web viewer of {path}: {web_address(args.web_port, args.grpc_port)} "
                  "(Ctrl-C to stop)", flush=True)
        child = subprocess.Popen(command)
        try:
            return child.wait()
        except KeyboardInterrupt:
            child.terminate()
            try:
                child.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
            return EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Summary, picture, web viewer or native viewer."""
    if args.json and not args.summary:
        raise CliError("--json goes with --summary")
    path = recording_path(args)
    if args.png is not None:
        from harness.benchreport import require_matplotlib

        require_matplotlib("--png")  # before reading: say what is missing at once
    from station.recording import format_summary, read_recording, summarise

    recording = read_recording(path)
    if args.png is None and not args.summary:
        return _view(args, path, recording.has_blueprint)
    summary = summarise(recording)
    if args.png is not None:
        from station.runreport import write_report

        write_report(args.png, path, recording, summary)
        print(args.png)
    elif args.json:
        print(json.dumps(asdict(summary)))
    else:
        print("\n".join(format_summary(path, summary)))
    return EXIT_OK
