"""`vtrack demo`: the main job in one command, the simulator in lockstep with the real vehicle-service loop.

By default a 2 m figure-eight that crosses from concrete onto sand with the centre of gravity 0.03 m
forward, tracked by the paper's method (sphere-AR prediction of the virtual robot). It prints a short
table of the true tracking errors, and the rerun recording it wrote with the command that opens it.
Exit status: 0 when the run went as asked, 1 when it faulted, diverged or could not start, 2 on bad
usage (unknown names list the valid ones).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Any

from harness.errors import EXIT_REFUSED, CliError

DEFAULT_LOG_DIR = Path("runs")
VIEWER_PORT = 9876  # rerun's default gRPC port
VIEWER_TIMEOUT_S = 3.0  # after rr.spawn's own wait for the port


def add_parser(subparsers: Any) -> None:
    """Register `vtrack demo` on the `vtrack` command's subparsers."""
    parser = subparsers.add_parser(
        "demo", help="the main job: simulator + vehicle service in lockstep, a figure-eight onto sand",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="demo", metavar="NAME", help="scenario (default: demo)")
    parser.add_argument("--controller", default="predicted", metavar="NAME",
                        help="controller (default: predicted, the paper's method)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="simulator seed (default 0)")
    parser.add_argument("--log-dir", type=Path, default=DEFAULT_LOG_DIR, metavar="DIR",
                        help=f"directory of the rerun recording (default: ./{DEFAULT_LOG_DIR})")
    parser.add_argument("--realtime", action="store_true", help="pace the run by the wall clock")
    parser.add_argument("--viewer", action="store_true",
                        help="also stream to a live rerun viewer (spawned, or the one already running)")
    parser.add_argument("--can-log", type=Path, metavar="FILE",
                        help="record the CAN traffic too, as vtrack-bridge --can-log (.blf, .asc, .log)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S simulated seconds of tracking (default: the whole scenario)")
    parser.set_defaults(func=run)


class _Pacer:
    """Sleeps so that simulated time advances no faster than the wall clock (--realtime)."""

    def __init__(self) -> None:
        self._origin: tuple[float, float] | None = None

    def __call__(self, t: float) -> None:
        now = time.monotonic()
        if self._origin is None:
            self._origin = (now, t)
            return
        ahead = (t - self._origin[1]) - (now - self._origin[0])
        if ahead > 0:
            time.sleep(ahead)


def _wait_for_viewer(port: int, timeout_s: float) -> None:
    """Wait until a rerun viewer accepts connections on 127.0.0.1:port, else raise CliError."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() >= deadline:
                raise CliError(f"--viewer: no rerun viewer answers on 127.0.0.1:{port} after {timeout_s:g} s "
                               f"(no display? run without --viewer and open the recording later)") from None
            time.sleep(0.2)


def _stream_to_viewer(recorder: Any) -> None:
    """Tee the recorder's stream to a live viewer (spawned, or the one already running) and its file.

    bridge.recorder.Recorder has no option for a second sink, so this replaces its stream's sinks
    (file + gRPC) right after construction, before anything but the recording's header (name,
    properties, static scene) was logged, and sends that again. (Proposed: use Recorder(viewer_url=...).)
    """
    import rerun as rr

    from bridge.recorder import blueprint

    stream = recorder._rec  # private: see the docstring
    stream.set_sinks(rr.FileSink(recorder.path), rr.GrpcSink(f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"),
                     default_blueprint=blueprint())
    recorder.send_header()


def _table(rows: list[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    """Run the demo and print its table and recording."""
    from sim.scenarios import SCENARIO_NAMES
    from vtrack.strategies import STRATEGY_NAMES

    if args.scenario not in SCENARIO_NAMES:
        raise CliError(f"unknown scenario {args.scenario!r}; valid scenarios: {', '.join(SCENARIO_NAMES)}",
                       EXIT_REFUSED)
    if args.controller not in STRATEGY_NAMES:
        raise CliError(f"unknown controller {args.controller!r}; valid controllers: "
                       f"{', '.join(STRATEGY_NAMES)}", EXIT_REFUSED)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise CliError(f"--duration must be > 0 seconds, got {args.duration}", EXIT_REFUSED)
    try:
        return _demo(args)
    except OSError as exc:
        raise CliError(f"cannot write the recording: {exc}") from None


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from bridge.config import default_config
    from bridge.recorder import Recorder, recording_path
    from harness.benchrun import RunSpec, calibrate, record_of, run_lockstep
    from sim.scenarios import scenario

    started = time.perf_counter()
    sc = scenario(args.scenario)
    trajectory = sc.trajectory()
    print(f"vtrack demo: {sc.name}: {sc.description}; controller {args.controller}, seed {args.seed}")
    fixed = None
    if args.controller == "fixed":
        robot, cycles = calibrate()
        fixed = (robot.x, robot.y, robot.tread)
        print(f"fixed controller: x_o' = {robot.x:+.4f} m, y_o' = {robot.y:+.4f} m, T' = {robot.tread:.4f} m "
              f"(identified from {cycles} cycles of a calibration run on concrete)")
    if args.viewer:
        import rerun as rr

        from harness.viewer import rerun_binary

        rr.spawn(port=VIEWER_PORT, connect=False, executable_path=rerun_binary(),
                 recording=rr.RecordingStream("vtrack-viewer"))  # spawn only: no data goes through it
        _wait_for_viewer(VIEWER_PORT, VIEWER_TIMEOUT_S)
    can_log = None
    if args.can_log is not None:  # before the recording: a refused log leaves no recording behind
        from bridge.can_io import CanLog, CanOpenError

        try:
            can_log = CanLog(args.can_log)
        except CanOpenError as exc:
            raise CliError(str(exc), EXIT_REFUSED) from None
    vehicle_id = default_config().vehicle_id
    args.log_dir.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(recording_path(args.log_dir, vehicle_id), vehicle_id=vehicle_id,
                        strategy=args.controller)
    if args.viewer:
        _stream_to_viewer(recorder)
    spec = RunSpec(sc.name, args.controller, args.seed, fixed, max_time=args.duration)
    total = min(trajectory.duration, args.duration or math.inf)
    bar = tqdm(total=round(total, 1), unit="s", desc="tracking", file=sys.stderr, dynamic_ncols=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated [{elapsed}]")

    def progress(t: float, _fraction: float) -> None:
        bar.update(round(min(max(t, 0.0), total), 1) - bar.n)

    run_started = time.perf_counter()
    try:
        run = run_lockstep(spec, recorder=recorder, progress=progress,
                           pace=_Pacer() if args.realtime else None, can_log=can_log)
    finally:
        bar.close()
        recorder.close()
        if can_log is not None:
            can_log.close()
    wall = time.perf_counter() - run_started
    record = record_of(spec, run, wall)
    print()
    print(_table(_rows(record, run.result.sim_time_s, wall, time.perf_counter() - started)))
    if recorder.failed:
        print(f"\nrecording failed: {recorder.failed}")
    else:
        print(f"\nrecording: {recorder.path}")
        print(f"open it:   {_vtrack_command()} review {recorder.path}")
    if can_log is not None:
        print(f"CAN log:   {can_log.path}" + (f" (failed: {can_log.failed})" if can_log.failed else ""))
    return 1 if record["error"] else 0


def _rows(record: dict[str, Any], sim_time: float, wall: float, total_wall: float) -> list[tuple[str, str]]:
    def cm(key: str) -> str:
        value = record[key]
        return "n/a" if value is None else f"{value * 100:.2f} cm"

    heading = record["heading_rms_rad"]
    finished = record["finished_after_s"]
    faults = record["faults"]
    return [
        ("RMS position error", cm("rms_m") + "  (true vehicle centre vs desired, same time)"),
        ("max position error", cm("max_m")),
        ("RMS heading error", "n/a" if heading is None else f"{math.degrees(heading):.2f} deg  (the "
         "virtual-robot controllers turn the body by alpha, paper Eq. 11, on purpose)"),
        ("time", (f"FINISHED after {finished:.2f} s" if finished is not None
                  else f"not finished ({record['final_state']})")
         + f"; {sim_time:.1f} s simulated in {wall:.1f} s ({sim_time / wall:.0f} x real time), "
           f"{total_wall:.1f} s in all"),
        ("faults", "none" if not faults else "; ".join(faults)),
        ("result", "completed" if record["completed"]
         else f"FAILED: {record['error']}" if record["error"] else "not finished within the time limit"),
    ]


def _vtrack_command() -> str:
    """How the user can call this very `vtrack` (e.g. .venv/bin/vtrack when the venv is not active)."""
    me = Path(sys.argv[0]).resolve()
    on_path = shutil.which("vtrack")
    if me.name == "vtrack" and not (on_path and Path(on_path).resolve() == me):
        return os.path.relpath(me) if me.is_relative_to(Path.cwd()) else str(me)
    return "vtrack"
