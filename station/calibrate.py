"""`vtrack calibrate`: measure a crawler through its vehicle service with open-loop belt programs.

From the ground station, over zenoh: it uploads the belt programs of vtrack.calibration one after the
other (standstill, a straight run there and back, turning on the spot back and forth, then circles at
each radius in both directions, partial circles driven back to their start) and reads the service's
telemetry: the fused estimate and each program's raw sensor rows. It prints progress, stops the
vehicle and exits 4 if a run ends STOPPED or FAULT (or is interrupted), and writes:
- --json: the report (biases, noise, pose latency, drive lag, belt scale, ticks per metre, the
  virtual robot per radius and direction with its spread, and what is unreliable and why);
- --out: the profile TOML that `vtrack-bridge --config` takes as it is ([sensors] pose_latency_s and
  the biases, [fixed] and the per-radius [[fixed.table]]), reliable quantities only;
- --plot: the virtual robot against the radius, the latency fit, the standstill histograms.
Radii below the feasible minimum, or programs that would leave --area W,H (centred on the start pose,
W along its heading), are refused before anything moves.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import sys
import time
from pathlib import Path
from typing import Any

from harness.errors import EXIT_ERROR, EXIT_NOT_FINISHED, EXIT_OK, EXIT_REFUSED, EXIT_UNREACHABLE, CliError
from station.ground import add_network_options, check_vehicle_id, positive_float

END_MARGIN_S = 30.0  # a phase not FINISHED this long after its duration is given up (and stopped)
READY_RETRIES = 3
NOT_READY = "the vehicle is not ready"  # the service's refusal while its sensors or estimator settle


def _numbers(text: str, count: int | None = None) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values) or (count and len(values) != count):
        size = f"{count} " if count else ""
        raise argparse.ArgumentTypeError(f"expected {size}comma-separated numbers > 0, got {text!r}")
    return values


def add_parser(subparsers: Any) -> None:
    """Register `vtrack calibrate`."""
    parser = subparsers.add_parser(
        "calibrate", help="measure biases, latencies and the virtual robot with belt programs",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 done (unreliable quantities are named and left out of the profile), 1 bad "
        "input or a sign check failed (no profile written), 2 refused (radii, area, or by the vehicle), "
        "3 vehicle unreachable or silent, 4 a run ended STOPPED or FAULT (the vehicle is stopped)")
    add_network_options(parser)
    parser.add_argument("--out", metavar="PROFILE.toml", help="write the profile for vtrack-bridge --config")
    parser.add_argument("--json", metavar="REPORT.json", help="write the report as JSON")
    parser.add_argument("--plot", metavar="REPORT.png", help="draw the report")
    parser.add_argument("--radii", type=_numbers, default=[0.3, 0.6, 1.2], metavar="R,R,...",
                        help="circle radii (m, default 0.3,0.6,1.2)")
    parser.add_argument("--speed", type=positive_float, default=0.2, metavar="V",
                        help="speed of the straight run and the circles (m/s, default 0.2)")
    parser.add_argument("--arc", type=positive_float, default=360.0, metavar="DEG",
                        help="how much of each circle to drive (degrees, default 360; less is driven back)")
    parser.add_argument("--standstill", type=positive_float, default=5.0, metavar="S",
                        help="standing still for the biases and noise (s, default 5)")
    parser.add_argument("--straight", type=positive_float, default=2.0, metavar="S",
                        help="cruise time of the straight run, each way (s, default 2)")
    parser.add_argument("--area", type=lambda text: _numbers(text, 2), metavar="W,H",
                        help="free area around the start (m): W along the start heading, H across")
    parser.add_argument("--bridge-config", metavar="FILE",
                        help="the vehicle service's TOML configuration, for the vehicle and its limits "
                        "(default: the service's defaults)")
    parser.set_defaults(func=run)


def _stop(ground: Any, vehicle: str) -> None:
    """Best effort: the vehicle brakes and holds (STOPPED until reset)."""
    with contextlib.suppress(CliError):
        ground.ask(vehicle, "command", json.dumps({"command": "stop"}).encode())


def _next(inbox: queue.SimpleQueue[tuple[str, bytes]], timeout: float, what: str) -> dict[str, Any]:
    from station.ground import decode_json

    try:
        key, payload = inbox.get(timeout=timeout)
    except queue.Empty:
        raise CliError(f"no telemetry for {timeout:g} s {what}", EXIT_UNREACHABLE) from None
    return decode_json(payload, key)


def wait_ready(inbox: queue.SimpleQueue[tuple[str, bytes]], timeout: float, vehicle: str) -> None:
    """Until the vehicle's telemetry says it would accept an upload."""
    deadline = time.monotonic() + max(timeout, 10.0)
    sample: dict[str, Any] = {}
    while time.monotonic() < deadline:
        sample = _next(inbox, timeout, f"from {vehicle}")
        if sample.get("ready"):
            return
    raise CliError(f"{vehicle} is not ready for an upload: {sample.get('state')} ({sample.get('reason')})",
                   EXIT_REFUSED)


def drive_phase(ground: Any, vehicle: str, phase: Any, inbox: queue.SimpleQueue[tuple[str, bytes]],
                timeout: float, progress: Any) -> Any:
    """Upload one phase's program and collect its telemetry until FINISHED; exit 4 if it ends otherwise."""
    from vtrack.belts import belt_program_to_payload
    from vtrack.calibration import PhaseData

    payload = json.dumps(belt_program_to_payload(phase.program)).encode()
    for _ in range(READY_RETRIES):  # a moment "not ready" between programs (e.g. a late pose fix) passes
        reply = ground.ask(vehicle, "trajectory", payload)
        if reply.get("accepted") is True or not str(reply.get("error", "")).startswith(NOT_READY):
            break
        wait_ready(inbox, timeout, vehicle)
    if reply.get("accepted") is not True:
        raise CliError(f"{phase.name}: refused by {vehicle}: {reply.get('error', 'no reason given')}",
                       EXIT_REFUSED)
    run_id = reply.get("id")
    data = PhaseData()
    deadline = time.monotonic() + phase.program.duration + END_MARGIN_S
    base = progress.n
    while True:
        if time.monotonic() > deadline:
            raise CliError(f"{phase.name}: belt program {run_id} has not finished in time", EXIT_UNREACHABLE)
        sample = _next(inbox, timeout, f"while driving {phase.name} (belt program {run_id})")
        if sample.get("trajectory_id") != run_id:
            continue  # from before the upload
        data.add(sample)
        program = sample.get("program") or {}
        progress.n = round(base + min(float(program.get("t", 0.0)), phase.program.duration), 2)
        progress.refresh()
        state = sample.get("state")
        if state == "FINISHED":
            progress.n = round(base + phase.program.duration, 2)
            return data
        if state in ("STOPPED", "FAULT"):
            raise CliError(f"{phase.name}: belt program {run_id} ended {state}: {sample.get('reason')}; the "
                           "vehicle is stopped (reset it when safe)", EXIT_NOT_FINISHED)


def run(args: argparse.Namespace) -> int:
    """Plan, drive every phase, analyse, write; the exit code."""
    from tqdm import tqdm

    from bridge.config import ConfigError, load_config
    from station.ground import Ground, vehicle_key
    from vtrack.calibration import build_report, plan_calibration, profile_toml
    from vtrack.errors import VtrackError

    vehicle = check_vehicle_id(args.vehicle)
    try:
        config = load_config(args.bridge_config)
    except ConfigError as exc:
        raise CliError(str(exc), EXIT_ERROR) from None
    try:
        plan = plan_calibration(config.vehicle, speed=args.speed, radii=args.radii, arc_deg=args.arc,
                                standstill_s=args.standstill, straight_s=args.straight,
                                area=tuple(args.area) if args.area else None)
    except VtrackError as exc:
        raise CliError(f"refused before anything moved: {exc}", EXIT_REFUSED) from None
    print(f"calibrating {vehicle}: {len(plan.phases)} belt programs, {plan.duration:.0f} s of driving",
          file=sys.stderr, flush=True)
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    data = {}
    with Ground.from_args(args) as ground:
        ground.subscribe(vehicle_key(vehicle, "telemetry"), inbox)
        try:
            wait_ready(inbox, args.timeout, vehicle)
            with tqdm(total=round(plan.duration, 2), unit="s", file=sys.stderr, disable=None, leave=False,
                      bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s") as bar:
                for phase in plan.phases:
                    bar.set_description(phase.name)
                    if bar.disable:
                        print(f"calibrate: {phase.name} ({phase.program.duration:.1f} s)", file=sys.stderr,
                              flush=True)
                    data[phase.name] = drive_phase(ground, vehicle, phase, inbox, args.timeout, bar)
        except BaseException:
            _stop(ground, vehicle)
            raise
    report = build_report(plan, data)
    report["vehicle_id"] = vehicle
    if args.json:
        _write(args.json, json.dumps(report, indent=2) + "\n")
    if args.plot:
        from station.calibplot import plot_report

        plot_report(report, args.plot)
    print(summary(report))
    for problem in report["problems"]:
        print(f"vtrack calibrate: {problem}", file=sys.stderr)
    if not report["signs_ok"]:
        raise CliError("a sign check failed: fix the firmware's signs first (no profile written)", EXIT_ERROR)
    if args.out:
        _write(args.out, profile_toml(report, vehicle_id=vehicle,
                                      pose_timeout_s=config.sensors.pose_timeout_s))
    return EXIT_OK


def _write(path: str, text: str) -> None:
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise CliError(f"cannot write {path!r}: {exc.strerror}", EXIT_ERROR) from None


def _fmt(value: float | None, scale: float = 1.0, digits: int = 4) -> str:
    return "unmeasured" if value is None else f"{value * scale:.{digits}f}"


def summary(report: dict[str, Any]) -> str:
    """The report in a few lines."""
    accel = report["accel_bias_mps2"]
    lines = [
        f"gyro bias        {_fmt(report['gyro_bias_rad_s'], digits=5)} rad/s",
        "accel bias       " + ("unmeasured" if accel is None else " ".join(f"{a:+.3f}" for a in accel))
        + " m/s^2",
        f"pose latency     {_fmt(report['pose_latency_s'], 1e3, 1)} ms",
        f"drive lag        {_fmt(report['drive_lag_s'], 1e3, 1)} ms",
        f"belt scale       {_fmt(report['belt_scale'])}",
        f"ticks per metre  {_fmt(report['ticks_per_metre'], digits=0)}",
    ]
    for r in report["virtual_robot"]:
        head = f"circle {r['radius_m']:>5g} m {r['direction']:<3}"
        if r["tread_m"] is None:
            lines.append(f"{head}  unmeasured ({r['samples']} samples)")
        else:
            s = r["spread"]
            lines.append(f"{head}  x_o' {r['x_m']:+.3f} +-{s['x_m']:.3f}  "
                         f"y_o' {r['y_m']:+.3f} +-{s['y_m']:.3f}  "
                         f"T' {r['tread_m']:.3f} +-{s['tread_m']:.3f} m  ({r['samples']} samples"
                         f"{'' if r['reliable'] else ', unreliable'})")
    return "\n".join(lines)
