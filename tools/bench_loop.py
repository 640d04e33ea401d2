"""Benchmark: vtrack-bridge's 100 Hz loop against vtrack-sim on a udp_multicast bus, as two processes.

Prints the loop's period jitter (p99, max), the newest-frame-to-command latency, overruns and the
service's resident memory, next to a baseline measured at the same time: a bare sleep-until-deadline
loop in a third process (what the machine's timer and scheduler give at best, under the same load).
The bridge tracks a circle the whole time, so every cycle does the full work (estimation, prediction,
control, telemetry, recording).

    .venv/bin/python tools/bench_loop.py                 # 60 s, the issue's figure
    .venv/bin/python tools/bench_loop.py --duration 10   # shorter
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.testbench import Bench
from vtrack.paths import circle
from vtrack.payload import trajectory_to_payload

BASELINE = """
import json, sys, time
import numpy as np
duration, period = float(sys.argv[1]), float(sys.argv[2])
t0 = time.monotonic()
wakes = []
for k in range(int(duration / period)):
    deadline = t0 + k * period
    while (now := time.monotonic()) < deadline:
        time.sleep(deadline - now)
    wakes.append(now)
jitter = np.abs(np.diff(wakes) - period) * 1e3
print(json.dumps([float(np.percentile(jitter, 99)), float(jitter.max())]))
"""


def start_baseline(duration: float, period: float) -> subprocess.Popen[str]:
    """A loop that only sleeps to absolute deadlines, in its own process; prints [p99, max] jitter (ms)."""
    return subprocess.Popen([sys.executable, "-c", BASELINE, str(duration), str(period)],
                            stdout=subprocess.PIPE, text=True)


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB) from /proc."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of tracking (default 60)")
    parser.add_argument("--rate", type=float, default=100.0, help="control rate (default 100 Hz)")
    parser.add_argument("--no-recording", action="store_true", help="run the bridge without --log-dir")
    args = parser.parse_args()
    period = 1.0 / args.rate

    laps = args.duration * 0.3 / (2 * math.pi) + 0.5
    payload = trajectory_to_payload(circle(1.0, 0.3, laps=laps)) | {"frame": "vehicle"}
    with tempfile.TemporaryDirectory(prefix="vtrack-bench-") as tmp:
        recording = [] if args.no_recording else ["--log-dir", tmp]
        bench = Bench(tmp, bridge_args=["--rate", str(args.rate), "--log-level", "WARNING", *recording])
        with bench:
            bench.start()
            assert bench.bridge is not None
            bench.wait_ready()
            reply = bench.upload(payload)
            print(f"upload: {reply}", flush=True)
            if not reply.get("accepted"):
                return 1
            what = "without recording" if args.no_recording else "recording"
            print(f"tracking for {args.duration:g} s, {what}, the bare baseline loop beside ...", flush=True)
            baseline = start_baseline(args.duration, period)
            end = time.monotonic() + args.duration
            peak_rss = 0.0
            while time.monotonic() < end:
                peak_rss = max(peak_rss, rss_mb(bench.bridge.pid))
                bench.next_telemetry(timeout=1.0)
            latest = bench.latest
            base_p99, base_max = json.loads(baseline.communicate(timeout=30)[0])
    loop = latest.get("loop", {})
    window = min(args.duration, 6000 * period)

    def ms(key: str) -> str:
        return f"{loop.get(key, math.nan):.3f}"

    rows = [
        ("period jitter p99 (ms)", ms("period_jitter_ms_p99"), f"{base_p99:.3f}", "<= 2"),
        ("period jitter max (ms)", ms("period_jitter_ms_max"), f"{base_max:.3f}", ""),
        ("latency, newest frame to command, p99 (ms)", ms("latency_ms_p99"), "", f"<= {1e3 * period:g}"),
        ("overruns", f"{loop.get('overruns')} in {loop.get('cycles')} cycles", "", "0"),
        ("resident memory, peak (MB)", f"{peak_rss:.0f}", "", "<= 200"),
    ]
    print(f"\n| {args.rate:g} Hz, last {window:g} s | vtrack-bridge | bare loop (baseline) | target |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"\nstate at the end: {latest.get('state')} ({latest.get('reason')})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
