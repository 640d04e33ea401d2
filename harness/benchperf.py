"""`vtrack bench --perf`: compute time of the control cycle by phase, lockstep speed, CAN bus load.

The cycle's phases are timed inside the real loop during a lockstep run of the demo scenario: the
loop's estimator, parameter source and controller are wrapped by timing proxies (the real objects do
the work; the proxies add a perf_counter pair per call, ~0.1 us). Each figure is printed with its
target and, where one makes sense, a baseline measured in the same run.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

PERF_SCENARIO = "demo"
PERF_CONTROLLER = "predicted"
CYCLE_MEDIAN_TARGET_US = 200.0
CYCLE_P99_TARGET_US = 500.0
SPEED_TARGET = 50.0  # times real time, with the vehicle service in the loop (issue 4)
SIM_ALONE_SECONDS = 60.0  # issue 4: 60 s of simulation in <= 1.2 s
BUS_LOAD_GUIDELINE = 0.30  # design guideline at 500 kbit/s (no target in the issue): room for error frames
_ESTIMATOR_INPUTS = ("belts", "gyro", "accel", "ground_velocity", "pose")


class _Phases:
    """Per-cycle accumulated seconds of each phase; a cycle closes when the loop writes."""

    def __init__(self) -> None:
        self.current = {"estimation": 0.0, "prediction": 0.0, "control": 0.0}
        self.cycles: list[dict[str, float]] = []

    def close(self) -> None:
        self.cycles.append(self.current)
        self.current = dict.fromkeys(self.current, 0.0)


def _timed(method: Callable[..., Any], ledger: Callable[[], dict[str, float]],
           key: str) -> Callable[..., Any]:
    """`method`, adding the seconds of each call to ledger()[key] (the ledger is replaced per cycle)."""
    clock = time.perf_counter

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return method(*args, **kwargs)
        finally:
            ledger()[key] += clock() - t0

    return timed


class _Timed:
    """A proxy that times the named methods of `target` into `phases` under `phase`."""

    def __init__(self, target: Any, phases: _Phases, phase: str, methods: tuple[str, ...]) -> None:
        self._target = target
        for name in methods:
            setattr(self, name, _timed(getattr(target, name), lambda: phases.current, phase))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


def _instrument(loop: Any) -> _Phases:
    """Time the loop's estimator (its measurement updates during read, and estimate), parameter source
    and controller; close a cycle at each write."""
    phases = _Phases()
    loop.estimator = _Timed(loop.estimator, phases, "estimation", ("estimate", *_ESTIMATOR_INPUTS))
    strategy = loop.strategy
    loop.strategy = replace(strategy, source=_Timed(strategy.source, phases, "prediction", ("update",)),
                            controller=_Timed(strategy.controller, phases, "control", ("command",)))
    write = loop.write

    def write_and_close(now: float) -> Any:
        frames = write(now)
        phases.close()
        return frames

    loop.write = write_and_close
    return phases


@dataclass(frozen=True, slots=True)
class Percentiles:
    median_us: float
    p99_us: float

    @classmethod
    def of(cls, seconds: list[float] | np.ndarray) -> Percentiles:
        values = np.asarray(seconds, dtype=float) * 1e6
        return cls(float(np.median(values)), float(np.percentile(values, 99)))


LOCKSTEP_PARTS = ("simulator", "loop read", "loop update", "loop write", "lockstep bookkeeping")
"""The parts of one lockstep step: the simulator (run_until and receive: physics, sensors, firmware,
encoding its frames), the loop's read (decoding, estimator inputs), update (estimation, prediction,
control, states) and write (encoding the command, the cycle record), and the rest (hand-over, truth)."""


class _StepSplit:
    """Per-step seconds of each of LOCKSTEP_PARTS, from timing wrappers set as instance attributes."""

    def __init__(self, lockstep: Any) -> None:
        self.steps: list[dict[str, float]] = []
        self._spent = dict.fromkeys(LOCKSTEP_PARTS[:-1], 0.0)
        sim, loop = lockstep.sim, lockstep.loop
        for target, name, part in ((sim, "run_until", "simulator"), (sim, "receive", "simulator"),
                                   (loop, "read", "loop read"), (loop, "update", "loop update"),
                                   (loop, "write", "loop write")):
            setattr(target, name, _timed(getattr(target, name), lambda: self._spent, part))
        step, clock = lockstep.step, time.perf_counter

        def timed_step() -> None:
            t0 = clock()
            step()
            total = clock() - t0
            spent = self._spent
            self.steps.append({**spent, "lockstep bookkeeping": total - sum(spent.values())})
            self._spent = dict.fromkeys(spent, 0.0)

        lockstep.step = timed_step


def _lockstep_run(transport: str = "virtual", instrument: str | None = None) -> tuple[Any, Any]:
    """The demo scenario in lockstep: (result, timings), timings being the loop's _Phases
    (instrument="phases"), the step's _StepSplit (instrument="split") or None."""
    from harness.benchrun import READY_TIMEOUT_S, wait_and_upload
    from harness.lockstep import Lockstep
    from sim.scenarios import scenario
    from vtrack.payload import trajectory_to_payload

    sc = scenario(PERF_SCENARIO)
    trajectory = sc.trajectory()
    with Lockstep(sc.sim_config(0), None, PERF_CONTROLLER, transport=transport) as lockstep:
        timings: Any = None
        if instrument == "phases":
            timings = _instrument(lockstep.loop)
        start = wait_and_upload(lockstep, trajectory_to_payload(trajectory), READY_TIMEOUT_S)
        if instrument == "split":
            timings = _StepSplit(lockstep)  # from acceptance on: the steps of the tracked run
        result = lockstep.run(start + sc.time_limit(trajectory))
    return result, timings


def _timed_run(transport: str) -> tuple[float, float]:
    """(simulated, wall-clock) seconds of one uninstrumented run; the run's records are dropped
    before the next measurement (a heap of live records makes the garbage collector slower)."""
    gc.collect()
    result, _ = _lockstep_run(transport)
    return result.sim_time_s, result.wall_time_s


def kalman_baseline_filter() -> tuple[Any, np.ndarray]:
    """The baseline's model: a bare filterpy KalmanFilter, 6 states and 3 measurements, and its z."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = np.eye(6) + np.eye(6, k=3) * 0.01
    kf.H = np.eye(3, 6, k=3)
    kf.Q *= 1e-4
    kf.R *= 1e-2
    return kf, np.zeros(3)


def kalman_baseline(n: int = 3000) -> Percentiles:
    """The baseline's predict + update in a tight loop (hot caches: the smallest a filterpy cycle costs)."""
    kf, z = kalman_baseline_filter()
    times = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        kf.predict()
        kf.update(z)
        times.append(clock() - t0)
    return Percentiles.of(times)


def _sim_alone(seconds: float) -> float:
    """Wall time of `seconds` of the demo scenario's simulation alone, stepped at the control period
    (physics and every sensor frame, no loop; the firmware brakes on its command timeout)."""
    from sim.scenarios import scenario
    from sim.simulator import Simulator

    sim = Simulator(scenario(PERF_SCENARIO).sim_config(0))
    started = time.perf_counter()
    for k in range(1, round(seconds / 0.01) + 1):
        sim.run_until(k * 0.01)
    return time.perf_counter() - started


def _verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def perf_report() -> str:
    """Measure everything and return the Markdown report."""
    from firmware_protocol.busload import bus_load

    t0 = time.perf_counter()
    _sim_alone(0.1)  # numba: load (or compile) the cached physics before anything is timed
    warm_up = time.perf_counter() - t0
    speeds = {transport: _timed_run(transport) for transport in ("virtual", "direct")}
    _, phases = _lockstep_run("direct", "phases")
    gc.collect()
    _, split_of_step = _lockstep_run("direct", "split")
    cycles = phases.cycles
    split = {name: Percentiles.of([c[name] for c in cycles]) for name in phases.current}
    total = Percentiles.of([sum(c.values()) for c in cycles])
    baseline = kalman_baseline()
    sim_wall = _sim_alone(SIM_ALONE_SECONDS)
    lines = [
        f"## Performance (`vtrack bench --perf`): scenario {PERF_SCENARIO}, controller {PERF_CONTROLLER}",
        "",
        f"Control cycle compute time, {len(cycles)} cycles of a lockstep run, timed inside the real loop:",
        "",
        "| phase | median [us] | p99 [us] | target |",
        "|---|---|---|---|",
    ]
    for name, p in split.items():
        lines.append(f"| {name} | {p.median_us:.1f} | {p.p99_us:.1f} | |")
    cycle_ok = total.median_us <= CYCLE_MEDIAN_TARGET_US and total.p99_us <= CYCLE_P99_TARGET_US
    lines.append(f"| **estimation + prediction + control** | **{total.median_us:.1f}** | "
                 f"**{total.p99_us:.1f}** | median <= {CYCLE_MEDIAN_TARGET_US:.0f}, "
                 f"p99 <= {CYCLE_P99_TARGET_US:.0f}: {_verdict(cycle_ok)} |")
    lines.append(f"| baseline: bare filterpy KalmanFilter predict + update (6 states, 3 measurements) | "
                 f"{baseline.median_us:.1f} | {baseline.p99_us:.1f} | |")
    sim_speed = SIM_ALONE_SECONDS / sim_wall
    lines += [
        "",
        "(estimation = the estimator's measurement updates during read plus its estimate; frame",
        "decoding and the state machine are outside the three phases.)",
        "",
        "| speed | measured | target |",
        "|---|---|---|",
    ]
    for transport, label in (("virtual", "frames through a python-can virtual bus"),
                             ("direct", "the same frames handed over directly")):
        sim_s, wall_s = speeds[transport]
        speed = sim_s / wall_s
        lines.append(f"| lockstep, simulator + vehicle-service loop ({label}) | {sim_s:.1f} s "
                     f"simulated in {wall_s:.2f} s = {speed:.0f} x real time | "
                     f">= {SPEED_TARGET:.0f} x: {_verdict(speed >= SPEED_TARGET)} |")
    lines += [
        f"| baseline: the simulator alone (physics 1 kHz + all sensor frames) | {SIM_ALONE_SECONDS:.0f} s in "
        f"{sim_wall:.2f} s = {sim_speed:.0f} x real time | 60 s in <= 1.2 s: {_verdict(sim_wall <= 1.2)} |",
        f"| numba warm-up (cached JIT load, or compile on a first run) | {warm_up:.2f} s | |",
        "",
        *_split_table(split_of_step),
        "",
        "| CAN bus load of the contract (worst-case bit stuffing) | frames/s | bit/s | load | guideline |",
        "|---|---|---|---|---|",
    ]
    for bitrate in (500e3, 1e6):
        load = bus_load(bitrate)
        guide = (f"<= {BUS_LOAD_GUIDELINE:.0%}: {_verdict(load.fraction <= BUS_LOAD_GUIDELINE)}"
                 if bitrate == 500e3 else "")
        lines.append(f"| {bitrate / 1e3:g} kbit/s | {load.frames_per_s:g} | {load.total_bits_per_s:.0f} | "
                     f"{load.fraction:.1%} | {guide} |")
    return "\n".join(lines)


def _split_table(split: _StepSplit) -> list[str]:
    """Where a lockstep step's time goes, against the budget of the speed target."""
    steps = split.steps
    budget_us = 1e6 * _control_period() / SPEED_TARGET
    means = {part: 1e6 * float(np.mean([s[part] for s in steps])) for part in LOCKSTEP_PARTS}
    total = sum(means.values())
    lines = [f"Lockstep step (one control period), {len(steps)} steps with the direct hand-over, mean times "
             f"(the budget of {SPEED_TARGET:.0f} x real time is {budget_us:.0f} us):",
             "", "| part | mean [us] | share |", "|---|---|---|"]
    lines += [f"| {part} | {us:.1f} | {us / total:.0%} |" for part, us in means.items()]
    loop = means["loop read"] + means["loop update"] + means["loop write"]
    lines.append(f"| **step** | **{total:.1f}** | {SPEED_TARGET:.0f} x needs <= {budget_us:.0f}; the loop "
                 f"alone takes {loop:.0f} |")
    return lines


def _control_period() -> float:
    from bridge.config import default_config

    return default_config().period_s


def run_perf() -> int:
    """Print the performance report."""
    print(perf_report())
    return 0
