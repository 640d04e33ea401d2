"""Running scenarios in lockstep (simulator + the real vehicle-service loop) for the demo and the bench.

One run = one scenario, one named controller, one seed: wait for the loop's estimator to converge,
upload the scenario's trajectory, step until FINISHED (or FAULT, or the scenario's time limit). A run
that raises, faults or diverges becomes a record with its error: the bench reports it, never hides it.
Runs are independent and deterministic under their seed, so the grid runs in any order on any number
of processes (spawn-safe: workers get plain picklable specs and import everything themselves).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from harness.benchreport import Trace
from sim.scenarios import CALIBRATION, Scenario, scenario
from vtrack.errors import VtrackError
from vtrack.kinematics import Motion, VirtualRobot
from vtrack.metrics import path_errors
from vtrack.trajectory import Trajectory

if TYPE_CHECKING:
    from bridge.can_io import CanLog
    from bridge.recorder import Recorder
    from harness.conditions import Condition
    from harness.lockstep import Lockstep, LockstepResult
    from vtrack.prediction import PredictorConfig
    from vtrack.vehicle import VehicleParams

log = logging.getLogger(__name__)

DIVERGED_M = 0.5
"""A run whose true vehicle centre gets farther than this from the desired path (m) has lost it: it is
stopped and counted failed."""
READY_TIMEOUT_S = 5.0
"""Simulated time allowed for the loop's estimator to converge before the upload (s)."""
CALIBRATION_SEED = 1000
"""Seed of the calibration run, apart from the bench's seeds 0..N-1."""
TRACE_STEP = 5
"""Every TRACE_STEP-th cycle goes into a figure's trace (20 Hz at the 100 Hz control rate)."""


class RunError(VtrackError):
    """A lockstep run could not start or went wrong (the message says how)."""


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of the grid (plain values: it crosses to a worker process)."""

    scenario: str
    controller: str
    seed: int
    fixed_robot: tuple[float, float, float] | None = None  # (x, y, tread) for "fixed"
    max_time: float | None = None  # cap on the simulated seconds after the upload (quick looks, tests)
    trace: bool = False  # keep the path for the figure
    condition: Condition | None = None  # a robustness-suite condition (its fields replace the scenario's)
    predictor: tuple[tuple[str, Any], ...] = ()  # PredictorConfig fields replaced for "predicted" (ablations)


@dataclass(frozen=True, slots=True)
class RunOutcome:
    """A run's JSON-ready record and, when asked for, its trace."""

    record: dict[str, Any]
    trace: Trace | None = None


def wait_and_upload(lockstep: Lockstep, trajectory_payload: dict[str, Any], timeout_s: float) -> float:
    """Step until the loop is ready for an upload (estimator converged, no stale sensor), upload, and
    return the time of acceptance. Raises RunError with the loop's reason when it is refused."""
    limit = lockstep.t + timeout_s
    every = max(1, round(0.1 / lockstep.period))
    while True:
        status = lockstep.loop.telemetry(lockstep.t).get("estimator") or {}
        if status.get("converged") and not status.get("stale"):
            break
        if lockstep.t >= limit:
            raise RunError(f"the loop was not ready for an upload after {timeout_s:g} s of simulated time: "
                           f"estimator {status or 'without an estimate'}")
        for _ in range(every):
            lockstep.step()
    reply = lockstep.upload(trajectory_payload)
    if not reply.get("accepted"):
        raise RunError(f"the vehicle service refused the trajectory: {reply.get('error')}")
    return lockstep.t


def _divergence_guard(lockstep: Lockstep, trajectory_arrays: dict[str, np.ndarray],
                      found: list[str]) -> Callable[[float, float], None]:
    """A progress callback that stops the run (a stop command) once the true vehicle centre is more than
    DIVERGED_M from the desired path (cross-track: a controller that only lags behind the clock has not
    diverged)."""
    path_x, path_y = trajectory_arrays["x"], trajectory_arrays["y"]

    def check(t: float, _fraction: float) -> None:
        truth = lockstep.sim.truth()
        finite = math.isfinite(truth.x) and math.isfinite(truth.y)
        distance = float(path_errors([truth.x], [truth.y], path_x, path_y)[0]) if finite else math.inf
        if not found and distance > DIVERGED_M:
            found.append(f"diverged: the vehicle centre is {distance:.2f} m > {DIVERGED_M} m from the path "
                         f"at t = {t - lockstep.loop.trajectory_start:.1f} s")
            lockstep.command({"command": "stop"})

    return check


@dataclass(frozen=True, slots=True)
class ScenarioRun:
    """A finished lockstep run of a scenario: the result, problems found, when the trajectory started."""

    result: LockstepResult
    problems: list[str]
    start: float  # simulation time of the upload's acceptance (the trajectory's t = 0)
    trajectory: Trajectory


def run_lockstep(spec: RunSpec, *, recorder: Recorder | None = None,
                 progress: Callable[[float, float], None] | None = None,
                 pace: Callable[[float], None] | None = None, can_log: CanLog | None = None) -> ScenarioRun:
    """Run one scenario in lockstep (its CAN traffic into `can_log` when given).

    `progress(t, fraction)` is called about ten times per simulated second; `pace(t)` likewise (the
    demo's --realtime sleeps in it). Raises VtrackError when the run cannot start.
    """
    from harness.lockstep import Lockstep
    from vtrack.payload import trajectory_to_payload

    sc = _scenario(spec.scenario)
    trajectory = sc.trajectory()
    fixed = None if spec.fixed_robot is None else VirtualRobot(*spec.fixed_robot)
    condition = spec.condition
    if condition is None:
        configs = (sc.sim_config(spec.seed), None)
        options: dict[str, Any] = {}
    else:  # the suite: the condition's simulator and service, and the truth for the parameter errors
        configs = (condition.sim_config(spec.seed), condition.bridge_config())
        options = {"transport": "direct"}
    if spec.predictor:
        vehicle = configs[1].vehicle if configs[1] is not None else sc.vehicle()
        options["predictor"] = predictor_config(vehicle, spec.predictor)
    with Lockstep(*configs, spec.controller, fixed_robot=fixed, recorder=recorder, can_log=can_log,
                  **options) as lockstep:
        start = wait_and_upload(lockstep, trajectory_to_payload(trajectory), READY_TIMEOUT_S)
        problems: list[str] = []
        guard = _divergence_guard(lockstep, trajectory.arrays(), problems)

        def on_progress(t: float, fraction: float) -> None:
            guard(t, fraction)
            if progress is not None:
                progress(t - start, fraction)
            if pace is not None:
                pace(t)

        limit = spec.max_time if spec.max_time is not None else sc.time_limit(trajectory)
        result = lockstep.run(start + limit, on_progress)
    return ScenarioRun(result, problems, start, trajectory)


def predictor_config(vehicle: VehicleParams, changes: tuple[tuple[str, Any], ...]) -> PredictorConfig:
    """The "predicted" strategy's configuration for `vehicle` with `changes` (field, value) applied."""
    from vtrack.prediction import PredictorConfig
    from vtrack.strategies import parameter_bounds

    return replace(PredictorConfig(**parameter_bounds(vehicle)), **dict(changes))


def _scenario(name: str) -> Scenario:
    return CALIBRATION if name == CALIBRATION.name else scenario(name)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


FIGURES = ("rms_m", "max_m", "final_m", "heading_rms_rad", "effort_mps", "effort_rate_mps2", "saturation_s",
           "duration_s", "path_rms_m", "path_max_m")
"""The per-run figures of a record (None when the run produced none)."""


def record_of(spec: RunSpec, run: ScenarioRun, wall_s: float) -> dict[str, Any]:
    """The JSON-ready record of a finished lockstep run; path_* are the cross-track errors (no timing)."""
    result, start = run.result, run.start
    errors = list(run.problems)
    if result.final_state == "FAULT":
        errors.append("; ".join(result.faults) or "FAULT")
    if result.metrics is None:
        errors.append("nothing was tracked")
    finished = next((t for t, s in result.states if s == "FINISHED"), None)
    record: dict[str, Any] = {
        "scenario": spec.scenario, "controller": spec.controller, "seed": spec.seed,
        "completed": bool(result.completed and not errors),
        "error": "; ".join(errors) or None,
        "final_state": result.final_state,
        "faults": list(result.faults),
        "finished_after_s": None if finished is None else finished - start,
        "sim_time_s": result.sim_time_s,
        "wall_s": wall_s,
    }
    figures: dict[str, float] = {} if result.metrics is None else asdict(result.metrics)
    if result.tracked.any():
        a = run.trajectory.arrays()
        tracked = result.tracked
        cross = path_errors(result.truth["x"][tracked], result.truth["y"][tracked], a["x"], a["y"])
        figures.update(path_rms_m=float(np.sqrt(np.mean(cross**2))), path_max_m=float(np.max(cross)))
    for key in FIGURES:
        record[key] = _finite_or_none(float(figures[key])) if key in figures else None
    if spec.condition is not None:
        record["condition"] = spec.condition.fields()
        record["parameters"] = _parameter_errors(spec.condition, result)
    return record


def _parameter_errors(condition: Condition, result: LockstepResult) -> dict[str, Any] | None:
    """RMS errors of the source's virtual robot and of raw paper Eq. 6 on the loop's estimate (held
    while unobservable, clipped to the sources' bounds) against the simulator's true instantaneous virtual
    robot, while tracking."""
    from vtrack.metrics import parameter_errors

    samples = parameter_samples(condition, result)
    if samples is None:
        return None
    truth, omega, source, raw, bounds = samples
    out = {"source": parameter_errors(truth, omega, source, **bounds),
           "eq6": parameter_errors(truth, omega, raw, **bounds)}
    return {name: {k: _finite_or_none(float(v)) if k != "samples" else v for k, v in errors.items()}
            for name, errors in out.items()}


def parameter_samples(condition: Condition, result: LockstepResult
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]] | None:
    """The tracked cycles' (true virtual robots, true w, the source's robots, raw Eq. 6's held while
    unobservable and clipped, the sources' bounds) for `vtrack.metrics.parameter_errors`; None without
    tracking."""
    from vtrack.metrics import clip_to_bounds
    from vtrack.strategies import parameter_bounds

    if not result.tracked.any():
        return None
    vehicle = condition.bridge_config().vehicle
    bounds = parameter_bounds(vehicle)
    tracked = result.tracked
    records = [r for r, k in zip(result.records, tracked, strict=True) if k]
    held, last = [], (0.0, 0.0, vehicle.gauge)
    for r in records:
        if r.measured is not None:
            last = r.measured
        held.append(last)
    raw = clip_to_bounds(np.array(held), **bounds)
    truth = np.column_stack([result.truth[k][tracked] for k in ("x_o", "y_o", "tread")])
    return truth, result.truth["omega"][tracked], np.array([r.predicted for r in records]), raw, bounds


def failed_record(spec: RunSpec, error: str, wall_s: float) -> dict[str, Any]:
    """The record of a run that raised before producing a result."""
    record = {"scenario": spec.scenario, "controller": spec.controller, "seed": spec.seed,
              "completed": False, "error": error, "final_state": None, "faults": [],
              "finished_after_s": None, "sim_time_s": None, "wall_s": wall_s}
    record.update(dict.fromkeys(FIGURES))
    return record


def trace_of(result: LockstepResult) -> Trace:
    """The tracked part of a run's true path and its position error, thinned for a figure."""
    tracked = result.tracked
    t = result.t[tracked][::TRACE_STEP]
    x = result.truth["x"][tracked][::TRACE_STEP]
    y = result.truth["y"][tracked][::TRACE_STEP]
    dx = result.desired.get("x", np.zeros(0))[::TRACE_STEP]
    dy = result.desired.get("y", np.zeros(0))[::TRACE_STEP]
    dtheta = result.desired.get("theta", np.zeros(0))[::TRACE_STEP]
    if dx.shape == x.shape and dtheta.shape == x.shape:
        error = np.hypot(x - dx, y - dy)
        lateral = -(x - dx) * np.sin(dtheta) + (y - dy) * np.cos(dtheta)  # left of the desired heading: +
    else:
        error = lateral = np.zeros_like(x)
    t0 = float(t[0]) if t.size else 0.0
    return Trace((t - t0).tolist(), x.tolist(), y.tolist(), error.tolist(), lateral.tolist())


def run_one(spec: RunSpec) -> RunOutcome:
    """Run one spec and never raise: any error becomes the record's "error" (worker entry point)."""
    started = time.perf_counter()
    try:
        run = run_lockstep(spec)
    except Exception as exc:  # a crashing controller is a result of the bench, not a crash of it
        log.debug("run %s failed", spec, exc_info=True)
        return RunOutcome(failed_record(spec, f"{type(exc).__name__}: {exc}", time.perf_counter() - started))
    record = record_of(spec, run, time.perf_counter() - started)
    return RunOutcome(record, trace_of(run.result) if spec.trace else None)


def motions_of(result: LockstepResult) -> list[Motion]:
    """The loop's measured motion (estimated body velocity and measured belt speeds) while tracking."""
    return [Motion(r.t, r.v_ox, r.v_oy, r.omega, r.belt_left, r.belt_right)
            for r, tracked in zip(result.records, result.tracked, strict=True) if tracked]


def calibrate(seed: int = CALIBRATION_SEED, max_time: float | None = None,
              condition: Condition | None = None) -> tuple[VirtualRobot, int]:
    """The "fixed" controller's constant virtual robot from a calibration run on concrete.

    The naive controller drives the calibration figure-eight (both turning directions, curvature 0 to
    3 1/m) and `strategies.identify_fixed_robot` fits constant parameters to the loop's own measured
    motion, as one would on the real vehicle. Returns the robot and the number of cycles used.
    `condition` (the suite's `calibration_condition`) calibrates another crawler.
    """
    from vtrack.strategies import identify_fixed_robot

    run = run_lockstep(RunSpec(CALIBRATION.name, "naive", seed, max_time=max_time, condition=condition))
    if run.problems or run.result.final_state == "FAULT":
        raise RunError(f"the calibration run failed: {'; '.join([*run.problems, *run.result.faults])}")
    motions = motions_of(run.result)
    return identify_fixed_robot(motions), len(motions)


def _quiet_worker() -> None:
    """Worker initialiser: the loop's expected warnings (e.g. a stopped diverged run) stay in the records."""
    logging.getLogger().addHandler(logging.NullHandler())
    logging.getLogger().setLevel(logging.ERROR)


class Pool:
    """Runs specs on `workers` spawned processes (in this process when workers == 1)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._executor = (None if workers <= 1 else ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_quiet_worker))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self._executor is not None:
            return self._executor.submit(fn, *args)
        future: Future[Any] = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:
            future.set_exception(exc)
        return future

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
