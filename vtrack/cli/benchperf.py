"""`vtrack bench --perf`: compute time of the control cycle by phase, lockstep speed, CAN bus load.

The cycle's phases are timed inside the real loop during a lockstep run of the demo scenario: the
loop's estimator, parameter source and controller are wrapped by timing proxies (the real objects do
the work; the proxies add a perf_counter pair per call, ~0.1 us). Each figure is printed with its
target and, where one makes sense, a baseline measured in the same run.
"""

from __future__ import annotations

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


class _Timed:
    """A proxy that times the named methods of `target` into `phases` under `phase`."""

    def __init__(self, target: Any, phases: _Phases, phase: str, methods: tuple[str, ...]) -> None:
        self._target = target
        for name in methods:
            setattr(self, name, self._wrap(getattr(target, name), phases, phase))

    @staticmethod
    def _wrap(method: Callable[..., Any], phases: _Phases, phase: str) -> Callable[..., Any]:
        clock = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return method(*args, **kwargs)
            finally:
                phases.current[phase] += clock() - t0

        return timed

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


def _lockstep_run(instrument: bool) -> tuple[Any, _Phases | None, float]:
    """The demo scenario in lockstep (optionally instrumented): (result, phases, time of acceptance)."""
    from bridge.lockstep import Lockstep
    from sim.scenarios import scenario
    from vtrack.cli.benchrun import READY_TIMEOUT_S, wait_and_upload
    from vtrack.payload import trajectory_to_payload

    sc = scenario(PERF_SCENARIO)
    trajectory = sc.trajectory()
    with Lockstep(sc.sim_config(0), None, PERF_CONTROLLER) as lockstep:
        phases = _instrument(lockstep.loop) if instrument else None
        start = wait_and_upload(lockstep, trajectory_to_payload(trajectory), READY_TIMEOUT_S)
        result = lockstep.run(start + sc.time_limit(trajectory))
    return result, phases, start


def _kalman_baseline(n: int = 3000) -> Percentiles:
    """A bare filterpy KalmanFilter predict + update on a 6-state, 3-measurement model (the baseline)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = np.eye(6) + np.eye(6, k=3) * 0.01
    kf.H = np.eye(3, 6, k=3)
    kf.Q *= 1e-4
    kf.R *= 1e-2
    z = np.zeros(3)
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
    result, _, _ = _lockstep_run(instrument=False)
    speed = result.sim_time_s / result.wall_time_s
    _, phases, _ = _lockstep_run(instrument=True)
    assert phases is not None
    cycles = phases.cycles
    split = {name: Percentiles.of([c[name] for c in cycles]) for name in phases.current}
    total = Percentiles.of([sum(c.values()) for c in cycles])
    baseline = _kalman_baseline()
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
        f"| lockstep, simulator + vehicle-service loop | {result.sim_time_s:.1f} s simulated in "
        f"{result.wall_time_s:.2f} s = {speed:.0f} x real time | >= {SPEED_TARGET:.0f} x: "
        f"{_verdict(speed >= SPEED_TARGET)} |",
        f"| baseline: the simulator alone (physics 1 kHz + all sensor frames) | {SIM_ALONE_SECONDS:.0f} s in "
        f"{sim_wall:.2f} s = {sim_speed:.0f} x real time | 60 s in <= 1.2 s: {_verdict(sim_wall <= 1.2)} |",
        f"| numba warm-up (cached JIT load, or compile on a first run) | {warm_up:.2f} s | |",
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


def run_perf() -> int:
    """Print the performance report."""
    print(perf_report())
    return 0
