"""The simulator and the real control loop in lockstep, in one process, through a python-can virtual bus.

Each control period: the simulator runs to the cycle time and its frames cross the virtual bus (with
`preserve_timestamps`, so a frame keeps its simulation time and receipt time = simulation time); the
loop reads, updates and writes at that time; its frames cross back to the simulated firmware. No wall
clock anywhere: a run is deterministic under the simulator's seed. The "oracle" strategy is handed the
true motion every cycle: its virtual robot (paper Eq. 6) and its drift. `predictor` replaces the
"predicted" strategy's configuration (ablations).

`can_log` (bridge.can_io.CanLog, the service's --can-log) records the frames both ways, the loop's marked
Tx, in simulation time.

transport="direct" hands the very same can.Message frames over without the virtual bus, which only
copies them (python-can deep-copies every frame it delivers: ~10 us each, ~100 us per cycle here).
The frames, their decoding and the results are identical; use it where speed matters (benchmarks).
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from bridge.can_io import CanLog
from bridge.config import BridgeConfig, default_config
from bridge.loop import ControlLoop
from bridge.recorder import Recorder
from firmware_protocol.messages import BridgeState
from recording.records import CycleRecord, Event, GroundRegion
from sim.simulator import SimConfig, Simulator
from vtrack.errors import VtrackError
from vtrack.kinematics import VirtualRobot
from vtrack.metrics import RunMetrics, desired_at, run_metrics
from vtrack.prediction import PredictorConfig
from vtrack.strategies import OracleParameters, make_strategy

log = logging.getLogger(__name__)

_END_STATES = (BridgeState.FINISHED, BridgeState.STOPPED, BridgeState.FAULT)
TRANSPORTS = ("virtual", "direct")
TRUTH_KEYS = ("x", "y", "theta", "x_o", "y_o", "tread", "omega")
"""LockstepResult.truth's arrays, one value per cycle."""


@dataclass(frozen=True)
class LockstepResult:
    """One lockstep run: per-cycle arrays (control rate), what happened, and the tracking metrics.

    The errors are those of the simulator's TRUE vehicle centre against the desired trajectory at the
    same time, over the cycles while tracking (from acceptance to FINISHED, or to the end of the run).
    """

    t: np.ndarray  # cycle times (s)
    truth: dict[str, np.ndarray]  # true x, y, theta of the vehicle centre and the true virtual robot
    # x_o, y_o, tread (paper Eq. 6 on the true motion, NaN while |w| < sim.truth.OMEGA_MIN), omega per cycle
    desired: dict[str, np.ndarray]  # desired x, y, theta at the tracked cycles (empty when none)
    tracked: np.ndarray  # bool per cycle: a trajectory was being tracked
    records: list[CycleRecord]
    states: list[tuple[float, str]]  # (time, state) at every change, starting with the initial state
    faults: list[str]  # FAULT event texts
    events: list[Event]
    final_state: str
    completed: bool  # reached FINISHED
    metrics: RunMetrics | None  # None when nothing was tracked
    sim_time_s: float
    wall_time_s: float
    upload_replies: list[dict[str, Any]] = field(default_factory=list)

    @property
    def rms_m(self) -> float:
        return float("inf") if self.metrics is None else self.metrics.rms_m

    @property
    def max_m(self) -> float:
        return float("inf") if self.metrics is None else self.metrics.max_m

    @property
    def heading_rms_rad(self) -> float:
        return float("inf") if self.metrics is None else self.metrics.heading_rms_rad

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


class Lockstep:
    """A Simulator and a ControlLoop joined by a private virtual bus pair; `upload()` then `run()`."""

    def __init__(
        self,
        sim_config: SimConfig,
        bridge_config: BridgeConfig | None = None,
        strategy_name: str | None = None,
        *,
        fixed_robot: VirtualRobot | None = None,
        recorder: Recorder | None = None,
        transport: str = "virtual",
        predictor: PredictorConfig | None = None,
        can_log: CanLog | None = None,
    ) -> None:
        if transport not in TRANSPORTS:
            raise VtrackError(f"unknown lockstep transport {transport!r}; valid: {', '.join(TRANSPORTS)}")
        self.config = bridge_config or default_config()
        self.sim = Simulator(sim_config)
        name = strategy_name or self.config.strategy
        robot = fixed_robot or VirtualRobot(*self.config.fixed_robot)
        strategy = make_strategy(name, self.config.vehicle, fixed_robot=robot, predictor=predictor,
                                 table=self.config.radius_table)
        self.loop = ControlLoop(self.config, strategy=strategy)
        self._oracle = strategy.source if isinstance(strategy.source, OracleParameters) else None
        self.recorder = recorder
        self.can_log = can_log
        if recorder is not None:
            layout = sim_config.ground_layout()
            recorder.ground_map(layout.default.name, [GroundRegion(r.name, r.ground.name, r.polygon)
                                                      for r in layout.regions])
        self.period = self.config.period_s
        self.t = 0.0
        self._k = 0
        self._buses: tuple[can.BusABC, can.BusABC] | None = None
        if transport == "virtual":
            channel = f"vtrack-lockstep-{uuid.uuid4().hex}"
            self._buses = (can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
                           can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
        self._records: list[CycleRecord] = []
        self._truth: list[tuple[float, ...]] = []
        self._tracked: list[bool] = []
        self._events: list[Event] = []
        self._states: list[tuple[float, str]] = [(0.0, self.loop.state.name)]
        self._replies: list[dict[str, Any]] = []

    def upload(self, payload: bytes | str | dict[str, Any]) -> dict[str, Any]:
        """Upload a trajectory at the current time (the reply; see ControlLoop.upload)."""
        reply = self.loop.upload(payload, self.t)
        self._replies.append(reply)
        self._collect()
        return reply

    def command(self, payload: bytes | str | dict[str, Any]) -> dict[str, Any]:
        """A stop/estop/reset command at the current time."""
        reply = self.loop.command(payload, self.t)
        self._collect()
        return reply

    def step(self) -> None:
        """One control period: simulate to the next cycle time, read, update, write, deliver."""
        self._k += 1
        self.t = now = self._k * self.period
        frames = self.sim.run_until(now)
        can_log = self.can_log
        if can_log is not None:
            for frame in frames:
                can_log.put(frame)
        if self._oracle is not None:
            self._oracle.set_true_motion(self.sim.true_motion())
        loop = self.loop
        if self._buses is None:
            loop.read([(frame.timestamp, frame) for frame in frames])
            loop.update(now)
            for frame in self._sent(loop.write(now)):
                self.sim.receive(frame)
        else:
            sim_bus, loop_bus = self._buses
            for frame in frames:
                sim_bus.send(frame)
            received = []
            while (msg := loop_bus.recv(0.0)) is not None:
                received.append((msg.timestamp, msg))
            loop.read(received)
            loop.update(now)
            for frame in self._sent(loop.write(now)):
                loop_bus.send(frame)
            while (msg := sim_bus.recv(0.0)) is not None:
                self.sim.receive(msg)
        record = loop.last_cycle
        assert record is not None
        self._records.append(record)
        self._tracked.append(record.desired is not None)
        if self.recorder is None:
            sim = self.sim
            self._truth.append((*sim.true_pose(), *sim.true_virtual_robot(), sim.true_yaw_rate()))
        else:  # the whole truth (ground lookup included) only when it is recorded
            truth = self.sim.truth()
            self._truth.append((truth.x, truth.y, truth.theta, truth.x_o, truth.y_o, truth.tread,
                                truth.omega))
            self.recorder.record(record)
            self.recorder.truth(truth)
        self._collect()

    def _sent(self, frames: list[can.Message]) -> list[can.Message]:
        """The loop's frames, marked Tx and logged as the service's CanIO.send does."""
        if self.can_log is not None:
            for frame in frames:
                frame.is_rx = False
                self.can_log.put(frame)
        return frames

    def _collect(self) -> None:
        events, paths = self.loop.drain_events()
        for event in events:
            self._events.append(event)
            if event.state is not None:
                self._states.append((event.t, event.state))
        if self.recorder is not None:
            for event in events:
                self.recorder.event(event)
            for path in paths:
                self.recorder.desired_path(path)

    def run(self, max_time: float, progress: Callable[[float, float], None] | None = None,
            *, settle_s: float = 0.0) -> LockstepResult:
        """Step until the loop enters FINISHED, STOPPED or FAULT (then `settle_s` more), or to `max_time`.

        A run begun in one of those states goes on to `max_time` (s of simulation time).
        `progress(t, fraction)` is called about ten times per simulated second.
        """
        started = time.perf_counter()
        t_begin = self.t
        changes = self.loop.state_changes
        end_at: float | None = None
        every = max(1, round(0.1 / self.period))
        while self.t < max_time - 1e-9:
            self.step()
            if progress is not None and self._k % every == 0:
                progress(self.t, self.loop.progress)
            if end_at is None and self.loop.state_changes != changes and self.loop.state in _END_STATES:
                end_at = self.t + settle_s
            if end_at is not None and self.t >= end_at - 1e-9:
                break
        return self._result(time.perf_counter() - started, self.t - t_begin)

    def close(self) -> None:
        """Release the virtual buses."""
        if self._buses is not None:
            for bus in self._buses:
                bus.shutdown()
            self._buses = None

    def __enter__(self) -> Lockstep:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _result(self, wall: float, sim_time: float) -> LockstepResult:
        records = self._records
        t = np.fromiter((r.t for r in records), float, len(records))
        truth = np.asarray(self._truth, dtype=float).reshape(-1, len(TRUTH_KEYS))
        metrics = None
        desired: dict[str, np.ndarray] = {}
        trajectory = self.loop.trajectory
        start = self.loop.trajectory_start
        tracked = np.asarray(self._tracked, dtype=bool) & (t >= start - 1e-9)
        if trajectory is not None and tracked.any():
            desired = desired_at(trajectory.arrays(), t[tracked] - start)
            try:
                metrics = run_metrics(
                    t[tracked], truth[tracked, 0], truth[tracked, 1], truth[tracked, 2], desired,
                    cmd_left=[r.cmd_left for r, k in zip(records, tracked, strict=True) if k],
                    cmd_right=[r.cmd_right for r, k in zip(records, tracked, strict=True) if k],
                    saturated=[r.saturated for r, k in zip(records, tracked, strict=True) if k],
                )
            except VtrackError as exc:
                log.warning("no metrics for this run: %s", exc)
        state = self.loop.state
        return LockstepResult(
            t=t,
            truth={key: truth[:, i] for i, key in enumerate(TRUTH_KEYS)},
            desired=desired,
            tracked=tracked,
            records=list(records),
            states=list(self._states),
            faults=[e.text for e in self._events if e.kind == "fault"],
            events=list(self._events),
            final_state=state.name,
            completed=any(s == BridgeState.FINISHED.name for _, s in self._states),
            metrics=metrics,
            sim_time_s=sim_time,
            wall_time_s=wall,
            upload_replies=list(self._replies),
        )
