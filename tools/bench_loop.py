"""Benchmark: vtrack-bridge's 100 Hz loop against vtrack-sim on a udp_multicast bus, as two processes.

Prints the loop's period jitter (p50, p99, max), the newest-frame-to-command latency, overruns, faults,
sensor gaps, the per-cycle compute (read, estimation, prediction, control: p50, p99) and the service's
resident memory, next to a baseline measured at the same time in a third process, at the loop's
SCHED_FIFO priority where permitted: a loop that sleeps to absolute deadlines (what the machine's timer
and scheduler give at best, under the same load) and at each wake-up runs one bare filterpy
predict + update. The cycle compute is given as a ratio to that same-cadence filterpy call (the
target's: run once per period, after a sleep, both find their caches evicted on a shared machine) and
to the same call in a tight loop (hot caches, `vtrack bench --perf`'s baseline), both measured in the
same run. The bridge tracks a circle the whole
time, so every cycle does the full work (estimation, prediction, control, telemetry, recording).
The simulator runs at real-time priority where permitted (SCHED_FIFO 70, every thread), as the
crawler's firmware would on its own microcontroller; `--stress N` starts N CPU-bound processes beside
them for the measured time.

    .venv/bin/python tools/bench_loop.py                              # 60 s
    .venv/bin/python tools/bench_loop.py --stress 2 --duration 120    # the issue's stressed target
    .venv/bin/python tools/bench_loop.py --duration 10                # shorter
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.config import load_config
from harness.benchperf import kalman_baseline
from harness.testbench import SIM_PRIORITY, Bench
from vtrack.paths import circle
from vtrack.payload import trajectory_to_payload

BASELINE = """
import json, sys, time
import numpy as np
from bridge.realtime import set_fifo
from harness.benchperf import kalman_baseline_filter
duration, period, priority = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
kf, z = kalman_baseline_filter()  # imports done before the priority: at FIFO they would stall the loop
policy = "OTHER"
if priority:
    try:
        set_fifo(priority)
        policy = f"FIFO {priority}"
    except OSError as exc:
        policy = f"OTHER ({exc.strerror})"
t0 = time.monotonic()
wakes, walls, cpus = [], [], []
for k in range(int(duration / period)):
    deadline = t0 + k * period
    while (now := time.monotonic()) < deadline:
        time.sleep(deadline - now)
    wakes.append(now)
    cpu = time.thread_time()
    kf.predict()
    kf.update(z)
    walls.append(time.monotonic() - now)
    cpus.append(time.thread_time() - cpu)
jitter = np.abs(np.diff(wakes) - period) * 1e3
print(json.dumps({"jitter_ms_p99": float(np.percentile(jitter, 99)), "jitter_ms_max": float(jitter.max()),
                  "kalman_us_p50": float(np.median(walls)) * 1e6,
                  "kalman_us_p99": float(np.percentile(walls, 99)) * 1e6,
                  "kalman_cpu_us_p50": float(np.median(cpus)) * 1e6, "policy": policy}))
"""


def start_baseline(duration: float, period: float, priority: int) -> subprocess.Popen[str]:
    """In its own process, at the loop's SCHED_FIFO priority where permitted: a loop that sleeps to
    absolute deadlines and, at each wake-up, runs the bare filterpy predict + update once (the same
    cadence as the service's cycle: caches as cold as the loop's). Prints its jitter and timings (JSON)."""
    return subprocess.Popen([sys.executable, "-c", BASELINE, str(duration), str(period), str(priority)],
                            stdout=subprocess.PIPE, text=True)


HOG = "while True: pass"


def start_hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """N CPU-bound processes at the ordinary priority (a camera driver, a SLAM node)."""
    return [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(n)]


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB) from /proc."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


POLICIES = {0: "OTHER", 1: "FIFO", 2: "RR", 3: "BATCH", 5: "IDLE"}


def thread_policies(pid: int) -> dict[str, int]:
    """How many of a process's threads run at each scheduling policy and priority, from /proc: a thread
    started after the service applied its priorities inherits its creator's (Linux), so none should be
    left at OTHER."""
    counts: dict[str, int] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        priority, policy = int(fields[37]), POLICIES.get(int(fields[38]), fields[38])
        key = f"{policy} {priority}" if priority else policy
        counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of tracking (default 60)")
    parser.add_argument("--rate", type=float, default=100.0, help="control rate (default 100 Hz)")
    parser.add_argument("--no-recording", action="store_true", help="run the bridge without --log-dir")
    parser.add_argument("--stress", type=int, default=0, metavar="N",
                        help="N CPU-bound processes beside the service while measuring (default 0)")
    parser.add_argument("--bridge-config", metavar="FILE", help="a TOML for the bridge (e.g. [realtime] off)")
    args = parser.parse_args()
    period = 1.0 / args.rate
    loop_priority = load_config(args.bridge_config).realtime.priority

    laps = (args.duration + 10.0) * 0.3 / (2 * math.pi) + 0.5
    payload = trajectory_to_payload(circle(1.0, 0.3, laps=laps)) | {"frame": "vehicle"}
    hogs: list[subprocess.Popen[bytes]] = []
    with tempfile.TemporaryDirectory(prefix="vtrack-bench-") as tmp:
        recording = [] if args.no_recording else ["--log-dir", tmp]
        config = ["--config", args.bridge_config] if args.bridge_config else []
        bench = Bench(tmp, bridge_args=["--rate", str(args.rate), "--log-level", "WARNING", *recording,
                                        *config])
        with bench:
            bench.start()
            assert bench.bridge is not None and bench.sim is not None
            sim_priority = bench.realtime_sim(SIM_PRIORITY)
            bench.wait_ready()
            reply = bench.upload(payload)
            print(f"upload: {reply}", flush=True)
            if not reply.get("accepted"):
                return 1
            first = bench.wait_state(["TRACKING"], 10.0)
            what = "without recording" if args.no_recording else "recording"
            print(f"tracking for {args.duration:g} s, {what}, {args.stress} CPU hog(s), simulator at "
                  f"{sim_priority}, the bare baseline loop beside ...", flush=True)
            hogs = start_hogs(args.stress)
            try:
                baseline = start_baseline(args.duration, period, loop_priority)
                end = time.monotonic() + args.duration
                peak_rss = 0.0
                while time.monotonic() < end:
                    peak_rss = max(peak_rss, rss_mb(bench.bridge.pid))
                    bench.next_telemetry(timeout=1.0)
                latest = bench.wait_telemetry(lambda s: True, 30.0)  # made now, not one queued earlier
                policies = thread_policies(bench.bridge.pid)
                kalman = kalman_baseline()  # in a tight loop, under the same load
                base = json.loads(baseline.communicate(timeout=60)[0])
            finally:
                for hog in hogs:
                    hog.kill()
                    hog.wait()
            faults = []
            while True:
                try:
                    message = bench.status.get_nowait()
                except queue.Empty:
                    break
                if message.get("state") == "FAULT":
                    faults.append(message.get("reason"))
        bridge_log = (Path(tmp) / "bridge.log").read_text(errors="replace").splitlines()
        overrun_reports = [line for line in bridge_log if "cycle overran" in line]
    loop = latest.get("loop", {})
    before = first.get("loop", {})
    cycles = loop.get("cycles", 0) - before.get("cycles", 0)
    overruns = loop.get("overruns", 0) - before.get("overruns", 0)
    window = min(args.duration, 12000 * period)
    compute_us = loop.get("compute_ms_p50", math.nan) * 1e3
    cadence_us = base["kalman_us_p50"]

    def ms(key: str) -> str:
        return f"{loop.get(key, math.nan):.3f}"

    rows = [
        ("period jitter p50 (ms)", ms("period_jitter_ms_p50"), "", ""),
        ("period jitter p99 (ms)", ms("period_jitter_ms_p99"), f"{base['jitter_ms_p99']:.3f}", "<= 2"),
        ("period jitter max (ms)", ms("period_jitter_ms_max"), f"{base['jitter_ms_max']:.3f}", "<= 10"),
        ("latency, newest frame to command, p99 (ms)", ms("latency_ms_p99"), "", f"<= {1e3 * period:g}"),
        ("overruns", f"{overruns} in {cycles} cycles ({100 * overruns / max(1, cycles):.2f} %)", "",
         "<= 0.1 %"),
        ("faults", f"{len(faults)}", "", "0"),
        ("sensor gaps (counted, longest)", f"{latest.get('gaps', {}).get('counts')}, "
         f"{latest.get('gaps', {}).get('longest_ms', 0.0):.0f} ms", "", ""),
        ("cycle compute p50 / p99 (ms)", f"{ms('compute_ms_p50')} / {ms('compute_ms_p99')}",
         f"filterpy predict+update once per period {cadence_us:.0f} / {base['kalman_us_p99']:.0f} us; "
         f"in a tight loop {kalman.median_us:.0f} / {kalman.p99_us:.0f} us", ""),
        ("cycle compute p50 / filterpy p50 once per period (the target's)", f"{compute_us / cadence_us:.1f}x",
         "1x", "<= 6x"),
        ("cycle compute p50 / filterpy p50 in a tight loop (hot caches)",
         f"{compute_us / kalman.median_us:.1f}x", "1x", ""),
        ("cycle compute p50 on the CPU clock (ms)", ms("compute_cpu_ms_p50"),
         f"once per period {base['kalman_cpu_us_p50']:.0f} us", ""),
        ("garbage collection in the slack, max (ms)", ms("gc_ms_max"), "", ""),
        ("resident memory, peak (MB)", f"{peak_rss:.0f}", "", "<= 200"),
    ]
    title = f"{args.rate:g} Hz, {args.stress} hog(s), percentiles over the last {window:g} s"
    print(f"\n| {title} | vtrack-bridge | baseline | target |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"\nbridge real-time: {latest.get('realtime')}; baseline loop: {base['policy']}")
    print(f"bridge threads by scheduling policy at the end: {policies}")
    print(f"state at the end: {latest.get('state')} ({latest.get('reason')})")
    for line in overrun_reports:
        print(f"bridge: {line}")
    for reason in faults:
        print(f"FAULT: {reason}")
    return 1 if faults else 0


if __name__ == "__main__":
    raise SystemExit(main())
