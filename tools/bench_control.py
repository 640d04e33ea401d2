"""Benchmark of one control-law call: `VirtualRobotController.command` and `RegulatedPurePursuit.command`
against a bare `kanayama` call (the baseline), closed-loop on an exact slipping plant along a figure-eight.

Run from the repository root:  .venv/bin/python -m tools.bench_control [--cycles N]
Prints median and p99 in microseconds per call. Budget: command() <= 40 us median on CPython.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

from vtrack import paths
from vtrack.controllers import Controller, VirtualRobotController
from vtrack.geometry import Pose2D
from vtrack.kanayama import DEFAULT_GAINS, kanayama
from vtrack.kinematics import VirtualRobot, advance_pose
from vtrack.pure_pursuit import RegulatedPurePursuit
from vtrack.virtual_trajectory import virtual_target

PERIOD = 0.01
PLANT = VirtualRobot(0.04, 0.01, 0.40)


def time_controller(controller: Controller, cycles: int) -> list[float]:
    """Microseconds per command() call over `cycles` closed-loop cycles (restarting the lap as needed)."""
    trajectory = paths.figure_eight(3.0, 0.3)
    laps = max(1, math.ceil(cycles * PERIOD / trajectory.duration))
    samples: list[float] = []
    clock = time.perf_counter_ns
    for _ in range(laps):
        controller.reset()
        pose = Pose2D(0.0, 0.0, 0.0)
        n = 0
        while len(samples) < cycles:
            t = n * PERIOD
            start = clock()
            out = controller.command(trajectory, t, pose, PLANT)
            samples.append((clock() - start) / 1000.0)
            if out.finished:
                break
            pose = advance_pose(pose, PLANT, out.command.right, out.command.left, PERIOD)
            n += 1
    return samples


def time_call(call: Callable[[], object], cycles: int) -> list[float]:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(cycles):
        start = clock()
        call()
        samples.append((clock() - start) / 1000.0)
    return samples


def report(name: str, samples: list[float], baseline: float | None) -> None:
    ordered = sorted(samples)
    median = statistics.median(ordered)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    ratio = f"  {median / baseline:5.1f} x baseline" if baseline else ""
    print(f"{name:<40} median {median:7.2f} us   p99 {p99:7.2f} us   (n={len(ordered)}){ratio}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=5000, help="control cycles per measurement")
    cycles = parser.parse_args().cycles
    trajectory = paths.figure_eight(3.0, 0.3)
    target = virtual_target(trajectory, 5.0, PLANT)
    pose = Pose2D(target.x, target.y - 0.01, target.theta)
    time_call(lambda: kanayama(target, pose, DEFAULT_GAINS), 1000)  # warm-up
    baseline = time_call(lambda: kanayama(target, pose, DEFAULT_GAINS), cycles)
    base = statistics.median(baseline)
    report("baseline: bare kanayama()", baseline, None)
    report("virtual_target() (Eqs. 11-14)", time_call(lambda: virtual_target(trajectory, 5.0, PLANT), cycles),
           base)
    report("VirtualRobotController.command", time_controller(VirtualRobotController(), cycles), base)
    report("  ... with max_belt_accel", time_controller(VirtualRobotController(max_belt_accel=2.0), cycles),
           base)
    report("RegulatedPurePursuit.command", time_controller(RegulatedPurePursuit(), cycles), base)


if __name__ == "__main__":
    main()
