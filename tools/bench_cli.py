"""Benchmark: how fast the ground station answers, next to `python -c "import zenoh, can"` in the same run.

Each round runs every case once as a fresh process, in turn, so that the machine's load falls on the
baseline and the commands alike; the table gives the median and the minimum over the rounds and
their ratios to the baseline's (on a loaded machine the minima are the steadier figure). The target
(issue 15): `vtrack --help` and `vtrack status` against a running vehicle service within 3x the
baseline, and "unreachable" within --timeout (default 2 s). The running service is vtrack-bridge
with vtrack-sim on a private udp_multicast bus (harness/testbench.py).

    .venv/bin/python tools/bench_cli.py              # 5 rounds
    .venv/bin/python tools/bench_cli.py --rounds 9
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from harness.testbench import Bench, free_tcp_port

TARGET_RATIO = 3.0


def vtrack_argv() -> list[str]:
    """The installed `vtrack` script beside this interpreter, or the entry point through -c."""
    script = Path(sys.executable).with_name("vtrack")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from station.main import main; sys.exit(main())"]


def timed(argv: list[str]) -> tuple[float, int]:
    """Wall time (s) and exit code of one run."""
    started = time.perf_counter()
    code = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False).returncode
    return time.perf_counter() - started, code


def rounds_argument(doc: str | None) -> int:
    """The benchmark's --rounds (default 5), its --help the script's docstring."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5, help="runs of each case (default 5)")
    return int(parser.parse_args().rounds)


def main() -> int:
    rounds = rounds_argument(__doc__)
    vtrack = vtrack_argv()
    refused = f"tcp/127.0.0.1:{free_tcp_port()}"
    waypoints_dir = tempfile.TemporaryDirectory(prefix="vtrack-bench-cli-")
    waypoints = Path(waypoints_dir.name) / "corners.csv"
    waypoints.write_text("x,y\n0,0\n1,0\n1,1\n")
    with tempfile.TemporaryDirectory(prefix="vtrack-bench-cli-") as tmp, Bench(tmp) as bench, \
            socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(64)  # accepts TCP, never answers zenoh's handshake
        hung = f"tcp/127.0.0.1:{silent.getsockname()[1]}"
        bench.start()
        bench.wait_ready()
        live = f"tcp/127.0.0.1:{bench.zenoh_port}"
        cases: dict[str, tuple[list[str], int]] = {
            'python -c "import zenoh, can" (baseline)': ([sys.executable, "-c", "import zenoh, can"], 0),
            "vtrack --help": ([*vtrack, "--help"], 0),
            "vtrack status (running bridge)": ([*vtrack, "status", "--connect", live], 0),
            "vtrack fleet (running bridge)": ([*vtrack, "fleet", "--connect", live], 0),
            "vtrack status (refused endpoint)": ([*vtrack, "status", "--connect", refused], 3),
            "vtrack fleet (refused endpoint)": ([*vtrack, "fleet", "--connect", refused], 3),
            "vtrack upload (refused endpoint; local check first)": ([
                *vtrack, "upload", "--waypoints", str(waypoints), "--speed", "0.3", "--connect", refused], 3),
            "vtrack status (silent peer, --timeout 2)": ([*vtrack, "status", "--connect", hung], 3),
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(rounds):
            for name, (argv, expected) in cases.items():
                wall, code = timed(argv)
                if code != expected:
                    print(f"{name}: exit {code}, expected {expected}", file=sys.stderr)
                    return 1
                times[name].append(wall)
    waypoints_dir.cleanup()
    walls = next(iter(times.values()))
    base_median, base_min = statistics.median(walls), min(walls)
    print(f"## Ground-station response ({rounds} rounds, wall time of a fresh process)\n")
    print("| command | median s | min s | median / baseline's | min / baseline's |")
    print("|---|---|---|---|---|")
    for name, walls in times.items():
        print(f"| {name} | {statistics.median(walls):.2f} | {min(walls):.2f} | "
              f"{statistics.median(walls) / base_median:.1f} | {min(walls) / base_min:.1f} |")
    for name in ("vtrack --help", "vtrack status (running bridge)"):
        print(f"\n{name}: {statistics.median(times[name]) / base_median:.1f}x the baseline by medians, "
              f"{min(times[name]) / base_min:.1f}x by minima (target <= {TARGET_RATIO:g}x)", end="")
    unreachable = max(statistics.median(w) for n, w in times.items() if "endpoint" in n or "silent" in n)
    print(f"\nslowest 'unreachable' {unreachable:.2f} s median (target: within --timeout, 2 s, plus the "
          "process's start; upload runs the vehicle's own validation first)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
