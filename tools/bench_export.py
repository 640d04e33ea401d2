"""Benchmark: `vtrack export` of the demo's recording beside `vtrack review --summary` of it, in one run.

The demo runs once (`vtrack demo --can-log`, the whole figure-eight); then each round runs, as fresh
processes in turn, `vtrack review --summary` (the baseline: the same recording reader), `vtrack export`
and `vtrack export --can-log`, so that the machine's load falls on all alike. The table gives the median
and the minimum over the rounds of the wall time and of the process's CPU time (user + system, less
sensitive to other jobs on a shared machine) and their ratios to the baseline's, and the sizes of the files.

    .venv/bin/python tools/bench_export.py              # 5 rounds
    .venv/bin/python tools/bench_export.py --rounds 9
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_cli import rounds_argument, timed, vtrack_argv  # tools/ is on the path of a script here


def cpu_of_children() -> float:
    """User + system CPU seconds of the finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    rounds = rounds_argument(__doc__)
    vtrack = vtrack_argv()
    with tempfile.TemporaryDirectory(prefix="vtrack-bench-export-") as tmp:
        runs = Path(tmp)
        log = runs / "can.log"
        subprocess.run([*vtrack, "demo", "--log-dir", str(runs), "--can-log", str(log)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        (rrd,) = runs.glob("*.rrd")
        out = runs / "run.mcap"
        merged = runs / "merged.mcap"
        cases = {
            "review --summary (baseline)": [*vtrack, "review", str(rrd), "--summary"],
            "export --mcap": [*vtrack, "export", str(rrd), "--mcap", str(out), "--force"],
            "export --mcap --can-log": [*vtrack, "export", str(rrd), "--mcap", str(merged), "--can-log",
                                        str(log), "--force"],
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        cpu: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(rounds):
            for name, argv in cases.items():
                before = cpu_of_children()
                seconds, code = timed(argv)
                if code != 0:
                    print(f"{name}: exit code {code}", file=sys.stderr)
                    return 1
                times[name].append(seconds)
                cpu[name].append(cpu_of_children() - before)
        print(f"demo recording {rrd.name}: {rrd.stat().st_size / 1e6:.2f} MB, CAN log "
              f"{log.stat().st_size / 1e6:.2f} MB ({len(log.read_text().splitlines())} frames); "
              f"MCAP {out.stat().st_size / 1e6:.2f} MB, with the CAN log "
              f"{merged.stat().st_size / 1e6:.2f} MB")
        print(f"{rounds} rounds, each a fresh process (s)")
        for what, figures in (("wall time", times), ("CPU time", cpu)):
            base = figures["review --summary (baseline)"]
            print(f"  {what:<30} {'median':>7} {'min':>7} {'median/base':>12} {'min/base':>9}")
            for name, t in figures.items():
                print(f"  {name:<30} {statistics.median(t):7.2f} {min(t):7.2f} "
                      f"{statistics.median(t) / statistics.median(base):12.2f} {min(t) / min(base):9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
