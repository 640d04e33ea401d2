"""Benchmark of the simulator's lockstep speed (issue 4: 60 s simulated in <= 1.2 s on one core).

    .venv/bin/python tools/bench_sim.py [--duration 60] [--repeat 3] [--no-compile]

Prints, for one run of `--duration` simulated seconds in 10 ms lockstep cycles (as the vehicle service's
lockstep drives it: run_until, then one MotorCommand received per cycle):
- the full simulator: physics at 1 kHz with 2 implicit substeps, every sensor frame encoded (~680/s),
  the firmware handling each command;
- the baseline in the same run: the physics core alone over the same time (no frames, no firmware);
- the numba core's compile time (a fresh process with an empty cache) and its load time from the
  cache (a fresh process after that), unless --no-compile.
Times are wall-clock and process CPU, best of --repeat.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_protocol.codec import Sequencer, encode_frame  # noqa: E402
from firmware_protocol.messages import Mode, MotorCommand  # noqa: E402
from sim.simulator import SimConfig, Simulator  # noqa: E402

CYCLE = 0.01


def lockstep(duration: float) -> tuple[float, float, int]:
    """(wall s, cpu s, frames) for the full simulator driven in lockstep with a command per cycle."""
    sim = Simulator(SimConfig())
    seq = Sequencer()
    frames = 0
    wall, cpu = time.perf_counter(), time.process_time()
    for k in range(1, round(duration / CYCLE) + 1):
        frames += len(sim.run_until(k * CYCLE))
        left, right = (0.2, 0.4) if k % 1000 < 500 else (0.4, 0.2)
        sim.receive(encode_frame(MotorCommand(left, right, Mode.DRIVE), seq.next(MotorCommand), sim.t))
    return time.perf_counter() - wall, time.process_time() - cpu, frames


def physics_only(duration: float) -> tuple[float, float]:
    """(wall s, cpu s) for the numba physics alone, stepped in the same 10 ms cycles."""
    sim = Simulator(SimConfig())
    physics = sim.physics
    physics.set_drives(0.2, 0.4, 2.0, True, True)
    steps = round(CYCLE * sim.config.physics_rate_hz)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(round(duration / CYCLE)):
        physics.advance(steps)
    return time.perf_counter() - wall, time.process_time() - cpu


def startup(cache_dir: str) -> float:
    """Seconds a fresh process takes to build its first Simulator with NUMBA_CACHE_DIR=cache_dir."""
    code = ("import time; t = time.perf_counter(); from sim.simulator import Simulator, SimConfig; "
            "Simulator(SimConfig()); print(time.perf_counter() - t)")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--repeat", type=int, default=3, help="runs, the best is reported (default 3)")
    parser.add_argument("--no-compile", action="store_true", help="skip the compile/load measurement")
    args = parser.parse_args()

    lockstep(1.0)  # warm up (loads the numba core)
    full = min((lockstep(args.duration) for _ in range(args.repeat)), key=lambda r: r[0])
    base = min((physics_only(args.duration) for _ in range(args.repeat)), key=lambda r: r[0])
    d = args.duration
    print(f"simulated {d:.0f} s in 10 ms lockstep cycles (best of {args.repeat}):")
    print(f"  full simulator (physics + {full[2]} frames + firmware): {full[0]:.3f} s wall, "
          f"{full[1]:.3f} s cpu -> {d / full[0]:.0f}x real time; {full[0] / d * 60:.3f} s per 60 s "
          "(target <= 1.2)")
    print(f"  baseline, physics core alone: {base[0]:.3f} s wall, {base[1]:.3f} s cpu "
          f"-> {d / base[0]:.0f}x real time")
    print(f"  frames and firmware cost {1e6 * (full[1] - base[1]) / full[2]:.1f} us cpu per frame")
    if not args.no_compile:
        with tempfile.TemporaryDirectory() as cache:
            cold = startup(cache)
            warm = startup(cache)
        print(f"numba core: first Simulator in a fresh process {cold:.2f} s with an empty cache (compile), "
              f"{warm:.2f} s from the cache (cache=True)")


if __name__ == "__main__":
    main()
