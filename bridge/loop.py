"""The vehicle service's control loop, ros2_control style: `read(frames)`, `update(now)`, `write(now)`.

A functional core for the shell: no threads, sockets, clocks or files; time is passed in (vehicle time
in seconds: the service's monotonic clock since start, or simulation time in lockstep). The same object
runs under the wall-clock scheduler of `vtrack-bridge` and in lockstep with the simulator.

States (firmware_protocol.BridgeState), and what the MotorCommand does in each:
- IDLE: no trajectory; COAST, zero speed. Uploads wait for a converged estimator and fresh sensors.
- TRACKING: the strategy's controller, or an open-loop belt program (bridge.belt_program); DRIVE.
- FINISHED: the end was reached; BRAKE.
- STOPPED: stop or estop command; BRAKE until reset.
- FAULT: a required sensor silent beyond its timeout + sensors.hiccup_s (a shorter gap decelerates
  the last command instead, bridge/sensor_gaps.py), CrawlerStatus FAULT/ESTOP or fault bits, the
  estimator diverged (or not converged beyond a grace time), a CAN bus error, a non-finite command:
  BRAKE from the very cycle it is noticed; only a reset command leaves it (to IDLE).
Stale sensors and convergence are checked outside IDLE only (the motors coast in IDLE), so the service
may start before the crawler; faults reported by the crawler or the estimator count in every state.
"""

from __future__ import annotations

import hashlib
import json
import json.scanner
import logging
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

import can
import numpy as np

from bridge.belt_program import BeltRun
from bridge.bus_watch import SenderWatch
from bridge.config import BridgeConfig
from bridge.scheduler import IDLE_STATS, LoopStats
from bridge.sensor_gaps import GapMonitor
from firmware_protocol.codec import (
    CounterCheck,
    CounterStatus,
    FrameError,
    Sequencer,
    decode_frame,
    encode_frame,
)
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    BridgeHeartbeat,
    BridgeState,
    CrawlerFault,
    CrawlerState,
    CrawlerStatus,
    ImuAccel,
    ImuGyro,
    Mode,
    MotorCommand,
    OdomPose,
    OdomVelocity,
    TrackPositions,
    TrackSpeeds,
)
from recording.records import CycleRecord, DesiredPath, Event
from vtrack.belts import BeltLimits, BeltProgram
from vtrack.errors import VtrackError
from vtrack.estimation import Estimate, EstimatorConfig, StateEstimator
from vtrack.geometry import Pose2D, rotate
from vtrack.kinematics import Motion, UnobservableError, VirtualRobot, virtual_robot
from vtrack.payload import parse_upload_payload
from vtrack.strategies import PredictedParameters, Strategy, make_strategy
from vtrack.trajectory import Trajectory, TrajectoryLimits

log = logging.getLogger(__name__)

COMMANDS = ("stop", "estop", "reset")
_OWN_MESSAGES = (MotorCommand, BridgeHeartbeat)  # our own frames, seen again on some buses
_CRAWLER_FAULT_STATES = (CrawlerState.FAULT, CrawlerState.ESTOP)
NO_CRAWLER_S = 1.0  # no crawler frame for this long: a warning (in IDLE the sensors are not checked)


@dataclass(frozen=True, slots=True)
class PreparedUpload:
    """An upload parsed and validated off the loop thread: a trajectory (in its frame), a belt program,
    or the refusal."""

    trajectory: Trajectory | None
    vehicle_frame: bool
    digest: str
    error: str | None = None
    program: BeltProgram | None = None


def parse_json_yielding(raw: bytes) -> Any:
    """json.loads with the json module's pure-Python scanner: ~6x slower, but each C call it makes is one
    short string or number, so the thread parsing hands the GIL to the loop every switch interval.
    json.loads holds the GIL throughout: a 6.6 MB upload stalled a 2 ms ticker thread 67 ms, 3.8 ms this
    way (`tools/bench_gil.py`). ValueError on bad UTF-8 or JSON."""
    decoder = json.JSONDecoder()
    decoder.scan_once = json.scanner.py_make_scanner(decoder)  # type: ignore[attr-defined]
    return decoder.decode(raw.decode("utf-8"))


def _robot_tuple(robot: VirtualRobot) -> tuple[float, float, float]:
    return (robot.x, robot.y, robot.tread)


def _number(value: float) -> float | None:
    """A float for JSON: None instead of NaN/inf (which a bug upstream would be)."""
    return value if math.isfinite(value) else None


class ControlLoop:
    """One vehicle's tracking loop. Not thread-safe: one thread calls everything except `prepare_upload`."""

    def __init__(self, config: BridgeConfig, *, strategy: Strategy | None = None) -> None:
        """`strategy` defaults to the configuration's (bridge.strategy, with [fixed] for "fixed")."""
        self.config = config
        vehicle = config.vehicle
        self.strategy = strategy or make_strategy(config.strategy, vehicle,
                                                  fixed_robot=VirtualRobot(*config.fixed_robot),
                                                  table=config.radius_table)
        s = config.sensors
        estimator_config = EstimatorConfig(
            gauge=vehicle.gauge,
            belts_timeout=s.belts_timeout_s,
            gyro_timeout=s.gyro_timeout_s,
            ground_velocity_timeout=s.ground_velocity_timeout_s,
            pose_timeout=s.pose_timeout_s,
            max_accel=s.max_accel_mps2,
            initial_gyro_bias=s.gyro_bias_rad_s,
            initial_accel_bias=s.accel_bias_mps2[:2],
            **config.estimator.estimator_fields(),
        )
        self.estimator = StateEstimator(estimator_config)
        self.gaps = GapMonitor(estimator_config, s.hiccup_s)
        self.senders = SenderWatch(NO_CRAWLER_S)
        self.stopping = False  # set by the shell while it brakes before exiting: silence is no fault
        self._pose_latency = s.pose_latency_s
        self.limits = replace(TrajectoryLimits.from_vehicle(vehicle),
                              max_samples=config.trajectory.max_samples)
        self.belt_limits = BeltLimits.from_vehicle(vehicle, config.trajectory.max_samples)
        self.program: BeltRun | None = None  # the belt program accepted last (None: a trajectory or none)
        self._sequencer = Sequencer()
        self._counters = CounterCheck()
        self.frames: Counter[str] = Counter()  # received frames by outcome: ok, crc, stale_counter, ...
        self.state = BridgeState.IDLE
        self.reason = "started"
        self.state_changes = 0
        self.status_changes = 0  # state changes and new bus warnings: each one publishes `status`
        self.trajectory: Trajectory | None = None
        self.trajectory_id: str | None = None
        self._uploads = 0
        self._t_start = 0.0
        self._t_last = 0.0
        self._changed_at = 0.0
        self._next_heartbeat: float | None = None
        self._newest_rx: float | None = None
        self._belts = (0.0, 0.0)  # last measured (left, right)
        self._crawler: CrawlerStatus | None = None
        self._bus_error: str | None = None
        self._unconverged_since: float | None = None
        self._events: list[Event] = []
        self._paths: list[DesiredPath] = []
        self._previous_state = BridgeState.IDLE
        self.timing: LoopStats = IDLE_STATS  # the scheduler's figures, refreshed by the shell
        self.period_ms = 1e3 * config.period_s  # this cycle's measured period, set by the shell
        # This cycle's outputs.
        self._estimate: Estimate | None = None
        self._robot = VirtualRobot(0.0, 0.0, vehicle.gauge)  # until the estimator has converged
        self._measured: VirtualRobot | None = None
        self._cmd = (0.0, 0.0, Mode.COAST)  # (left, right, mode)
        self._saturated = False
        self._error: tuple[float, float, float] | None = None
        self._desired: tuple[float, float, float] | None = None
        self.last_cycle: CycleRecord | None = None
        self.latency_s: float | None = None
        self._dispatch = {
            TrackSpeeds: self._on_track_speeds,
            ImuGyro: self._on_gyro,
            ImuAccel: self._on_accel,
            OdomVelocity: self._on_ground_velocity,
            OdomPose: self._on_pose,
            CrawlerStatus: self._on_status,
            TrackPositions: None,  # the belt speeds carry what the estimator needs
        }

    # -- read ------------------------------------------------------------------------------------

    def read(self, frames: Iterable[tuple[float, can.Message]]) -> None:
        """Decode received frames (receipt time, frame) into the estimator; bad ones are counted, ignored."""
        frames_seen = self.frames
        for t, frame in frames:
            try:
                decoded = decode_frame(frame)
            except FrameError as exc:
                frames_seen[exc.reason] += 1
                continue
            message = decoded.message
            kind = type(message)
            if kind in _OWN_MESSAGES:
                frames_seen["own"] += 1
                continue
            if decoded.counter is not None:
                self.senders.observe(kind.__name__, decoded.counter)
                status = self._counters.check(kind, decoded.counter)
                if status is CounterStatus.REPEATED:
                    frames_seen["stale_counter"] += 1
                    continue
                if status is CounterStatus.SKIPPED:
                    frames_seen["skipped_counter"] += 1
            handler = self._dispatch[kind]
            if handler is not None:
                try:
                    handler(t, message)
                except VtrackError:
                    frames_seen["rejected"] += 1
                    continue
            frames_seen["ok"] += 1
            if self.program is not None:
                self.program.observe(t, message)
            self.senders.heard(t)
            if self._newest_rx is None or t > self._newest_rx:
                self._newest_rx = t

    def _on_track_speeds(self, t: float, m: TrackSpeeds) -> None:
        self.estimator.belts(t, m.left_speed, m.right_speed)
        self._belts = (m.left_speed, m.right_speed)

    def _on_gyro(self, t: float, m: ImuGyro) -> None:
        self.estimator.gyro(t, m.rate_x, m.rate_y, m.rate_z)

    def _on_accel(self, t: float, m: ImuAccel) -> None:
        self.estimator.accel(t, m.accel_x, m.accel_y, m.accel_z)

    def _on_ground_velocity(self, t: float, m: OdomVelocity) -> None:
        self.estimator.ground_velocity(t, m.vx, m.vy, m.quality)

    def _on_pose(self, t: float, m: OdomPose) -> None:
        self.estimator.pose(t - self._pose_latency, m.x, m.y, m.theta)

    def _on_status(self, t: float, m: CrawlerStatus) -> None:
        self._crawler = m

    # -- update ----------------------------------------------------------------------------------

    def note_bus(self, healthy: bool, reason: str | None = None) -> None:
        """The shell reports the bus: an error is a FAULT (brake) until reset."""
        self._bus_error = None if healthy else (reason or "CAN bus error")

    def update(self, now: float) -> None:
        """Estimate, measured virtual robot (paper Eq. 6), the strategy's parameters, control, states."""
        dt, self._t_last = now - self._t_last, now
        estimate = self.estimator.estimate(now)
        self._estimate = estimate
        self._watch_bus(now)
        self._check_faults(now, estimate)
        source = self.strategy.source
        # Only the plan model uses the plan and the velocities' covariance (Eq. 6's): without it (the
        # paper's predictor alone, plan_model false) neither is worked out in the cycle.
        planned = isinstance(source, PredictedParameters) and source.predictor.config.plan_model
        motion = Motion(now, estimate.v_ox, estimate.v_oy, estimate.omega, estimate.v_l, estimate.v_r,
                        estimate.velocity_covariance() if planned else None)
        try:
            self._measured = virtual_robot(motion.v_ox, motion.v_oy, motion.omega, motion.v_r, motion.v_l)
        except UnobservableError:
            self._measured = None
        if planned:  # the plan model learns and predicts from the plan
            tracking = self.state is BridgeState.TRACKING and self.program is None
            source.set_plan(self.trajectory if tracking else None, now - self._t_start)
        if estimate.status.converged:
            self._robot = source.update(motion)
        self._error = self._desired = None
        self._saturated = False
        if self.state is BridgeState.TRACKING:
            if self.gaps.holding:
                self._decelerate(dt)
            elif self.program is not None:
                self._drive_program(now)
            else:
                self._track(now, estimate.pose)
        elif self.state is BridgeState.IDLE:
            self._cmd = (0.0, 0.0, Mode.COAST)
        else:
            self._cmd = (0.0, 0.0, Mode.BRAKE)

    def _track(self, now: float, pose: Pose2D) -> None:
        assert self.trajectory is not None
        t = now - self._t_start
        try:
            out = self.strategy.controller.command(self.trajectory, t, pose, self._robot)
            left, right = out.command.left, out.command.right
            if not (math.isfinite(left) and math.isfinite(right)):
                raise VtrackError(f"controller gave non-finite belt speeds ({left!r}, {right!r})")
        except VtrackError as exc:
            self._fault(now, f"controller: {exc}")
            return
        limit = self.config.vehicle.max_belt_speed
        self._cmd = (max(-limit, min(limit, left)), max(-limit, min(limit, right)), Mode.DRIVE)
        self._saturated = out.command.saturated
        self._error = (out.error.x, out.error.y, out.error.theta)
        point = self.trajectory.sample_tuple(t)
        self._desired = (point[1], point[2], point[3])
        if out.finished:
            self._set_state(now, BridgeState.FINISHED, f"end of trajectory {self.trajectory_id} reached")
            self._cmd = (0.0, 0.0, Mode.BRAKE)

    def _drive_program(self, now: float) -> None:
        assert self.program is not None
        speeds = self.program.command(now)
        if speeds is None:
            self._set_state(now, BridgeState.FINISHED, f"end of belt program {self.program.id} reached")
            self._cmd = (0.0, 0.0, Mode.BRAKE)
            return
        limit = self.config.vehicle.max_belt_speed  # validated on upload: this clamp never acts
        self._cmd = (max(-limit, min(limit, speeds[0])), max(-limit, min(limit, speeds[1])), Mode.DRIVE)

    def _decelerate(self, dt: float) -> None:
        """A sensor gap: the last command slowed at the vehicle's belt acceleration, curvature kept."""
        left, right, _ = self._cmd
        fastest = max(abs(left), abs(right))
        step = self.config.vehicle.max_belt_accel * max(0.0, dt)
        scale = max(0.0, fastest - step) / fastest if fastest > 0.0 else 0.0
        self._cmd = (left * scale, right * scale, Mode.DRIVE)

    def _watch_bus(self, now: float) -> None:
        for text in self.senders.check(now):
            log.warning("%s", text)
            self._events.append(Event(now, "WARN", text, "bus"))
            self.status_changes += 1

    def _watch_gaps(self, now: float, stale: tuple[str, ...]) -> tuple[str, ...]:
        """Gaps in, counted and reported as they end; the sensors dead beyond their hiccup tolerance."""
        ended, dead = self.gaps.update(now, stale)
        for gap in ended:
            text = (f"sensor gap: {gap.sensor} silent {1e3 * gap.silence_s:.0f} ms "
                    f"(decelerated while TRACKING; dead after {1e3 * self.gaps.hiccup_s:.0f} ms more)")
            log.warning("%s", text)
            self._events.append(Event(now, "WARN", text, "gap"))
        return dead

    def _check_faults(self, now: float, estimate: Estimate) -> None:
        status = estimate.status
        watched = self.state is not BridgeState.IDLE and not self.stopping
        dead = self._watch_gaps(now, status.stale if watched else ())
        if self.state is BridgeState.FAULT:
            return
        reason = None
        crawler = self._crawler
        if self._bus_error is not None:
            reason = f"CAN bus error: {self._bus_error}"
        elif crawler is not None and (crawler.state in _CRAWLER_FAULT_STATES or crawler.faults):
            names = "|".join(f.name or "" for f in CrawlerFault if crawler.faults & f) or "none"
            reason = f"crawler reports {crawler.state.name} (fault bits: {names})"
        elif status.diverged:
            reason = f"state estimator diverged: {status.diverged_reason}"
        elif watched:
            if dead:
                reason = (f"required sensor(s) silent beyond their timeout + "
                          f"{1e3 * self.gaps.hiccup_s:.0f} ms: {', '.join(dead)}")
            elif status.stale:
                pass  # a gap: decelerating, counted (bridge/sensor_gaps.py)
            elif not status.converged:
                if self._unconverged_since is None:
                    self._unconverged_since = now
                elif now - self._unconverged_since > self.config.estimator_grace_s:
                    reason = f"state estimator not converged for more than {self.config.estimator_grace_s} s"
            else:
                self._unconverged_since = None
        if reason is not None:
            self._fault(now, reason)

    def _fault(self, now: float, reason: str) -> None:
        self._set_state(now, BridgeState.FAULT, reason, level="ERROR", kind="fault")
        self._cmd = (0.0, 0.0, Mode.BRAKE)

    def _set_state(self, now: float, state: BridgeState, reason: str, *, level: str = "INFO",
                   kind: str = "state", force: bool = False) -> None:
        if state is self.state and not force:
            return
        self._previous_state, self.state, self.reason = self.state, state, reason
        self._changed_at = now
        self.state_changes += 1
        self.status_changes += 1
        self._unconverged_since = None
        previous = self._previous_state.name
        # A fault's text starts with "FAULT" (the recording's schema), once.
        text = (f"FAULT (from {previous}): {reason}" if state is BridgeState.FAULT
                else f"{previous} -> {state.name}: {reason}")
        (log.error if level == "ERROR" else log.info)("%s", text)
        self._events.append(Event(now, level, text, kind, state.name))

    # -- write -----------------------------------------------------------------------------------

    def write(self, now: float) -> list[can.Message]:
        """This cycle's MotorCommand (counter, CRC) and, at its rate, the BridgeHeartbeat."""
        left, right, mode = self._cmd
        frames = [encode_frame(MotorCommand(left, right, mode), self._sequencer.next(MotorCommand), now)]
        due = self._next_heartbeat
        if due is None or now >= due - 1e-9:
            period = 1.0 / self.config.heartbeat_hz
            due = (now if due is None else due) + period  # on its own grid, without drift
            self._next_heartbeat = due if due > now else now + period  # (after a stall: no burst)
            heartbeat = BridgeHeartbeat(self.state, PROTOCOL_VERSION)
            frames.append(encode_frame(heartbeat, self._sequencer.next(BridgeHeartbeat), now))
        self.latency_s = None if self._newest_rx is None else max(0.0, now - self._newest_rx)
        self.last_cycle = self._record()
        return frames

    def _record(self) -> CycleRecord:
        estimate = self._estimate
        pose = estimate.pose if estimate is not None else Pose2D(0.0, 0.0, 0.0)
        robot = self._robot
        ox, oy = rotate(pose.theta, robot.x, robot.y)
        return CycleRecord(
            t=self._t_last, state=int(self.state), x=pose.x, y=pose.y, theta=pose.theta,
            v_ox=estimate.v_ox if estimate else 0.0, v_oy=estimate.v_oy if estimate else 0.0,
            omega=estimate.omega if estimate else 0.0,
            belt_left=self._belts[0], belt_right=self._belts[1],
            cmd_left=self._cmd[0], cmd_right=self._cmd[1], mode=int(self._cmd[2]), saturated=self._saturated,
            predicted=_robot_tuple(robot), virtual_centre=(pose.x + ox, pose.y + oy),
            measured=None if self._measured is None else _robot_tuple(self._measured),
            sphere=self._sphere(), desired=self._desired, error=self._error,
            period_ms=self.period_ms, latency_ms=1e3 * (self.latency_s or 0.0),
            predicted_std=self._parameter_std(),
        )

    def _parameter_std(self) -> tuple[float, float, float] | None:
        """Standard deviations of the virtual robot's x_o', y_o', T' (m), for the strategy that has them."""
        source = self.strategy.source
        return source.predictor.std if isinstance(source, PredictedParameters) else None

    def _sphere(self) -> tuple[float, float] | None:
        """(beta, gamma) of the sphere-AR predictor (paper Eqs. 19-20), for the strategy that has one."""
        source = self.strategy.source
        if not isinstance(source, PredictedParameters):
            return None
        beta, gamma = source.predictor.sphere
        return (float(beta), float(gamma))

    # -- requests (uploads and commands) --------------------------------------------------------

    def prepare_upload(self, payload: bytes | str | dict[str, Any]) -> PreparedUpload:
        """Parse and validate an upload with vtrack.payload; reads only immutable configuration.

        Safe to call from another thread (the service's zenoh worker), so a large upload never stalls
        the loop. A "vehicle"-frame trajectory is kept relative and placed at the pose of acceptance.
        """
        parsed: Any = None
        if isinstance(payload, dict):
            raw = json.dumps(payload, sort_keys=True).encode()  # for the trajectory id only
            parsed = payload
        else:
            raw = payload.encode() if isinstance(payload, str) else bytes(payload)
            if len(raw) <= self.config.trajectory.max_bytes:
                try:
                    parsed = parse_json_yielding(raw)
                except ValueError:
                    parsed = None  # the library refuses it, naming the line and column
        digest = hashlib.sha1(raw).hexdigest()[:8]
        data: bytes | dict[str, Any] = parsed if isinstance(parsed, dict) else raw
        vehicle_frame = isinstance(parsed, dict) and parsed.get("frame") == "vehicle"
        try:
            upload = parse_upload_payload(
                data, limits=self.limits, belt_limits=self.belt_limits,
                x_o_bound=self.config.trajectory.x_o_bound,
                current_pose=Pose2D(0.0, 0.0, 0.0) if vehicle_frame else None,
                max_bytes=self.config.trajectory.max_bytes,
            )
        except VtrackError as exc:
            return PreparedUpload(None, vehicle_frame, digest, str(exc))
        if isinstance(upload, BeltProgram):
            return PreparedUpload(None, False, digest, program=upload)
        return PreparedUpload(upload, vehicle_frame, digest)

    def accept_upload(self, prepared: PreparedUpload, now: float) -> dict[str, Any]:
        """Start a prepared trajectory now (replacing any running one), or refuse leaving it undisturbed."""
        refusal = prepared.error or self.not_ready()
        if refusal is not None:
            self._events.append(Event(now, "WARN", f"upload refused: {refusal}", "refused"))
            log.warning("upload refused: %s", refusal)
            return {"accepted": False, "error": refusal}
        if prepared.program is not None:
            return self._accept_program(prepared.program, prepared.digest, now)
        trajectory = prepared.trajectory
        assert trajectory is not None and self._estimate is not None
        if prepared.vehicle_frame:
            trajectory = trajectory.transformed(self._estimate.pose)
        self._uploads += 1
        self.program = None
        self.trajectory = trajectory
        self.trajectory_id = f"{self._uploads:04d}-{prepared.digest}"
        self._t_start = now
        self.strategy.controller.reset()
        arrays = trajectory.arrays()
        self._paths.append(DesiredPath(now, self.trajectory_id, np.column_stack((arrays["x"], arrays["y"]))))
        self._events.append(Event(
            now, "INFO", f"trajectory {self.trajectory_id} accepted: {len(trajectory)} samples, "
            f"{trajectory.duration:.2f} s", "upload"))
        # A replaced trajectory is a status change too (same state, new trajectory).
        self._set_state(now, BridgeState.TRACKING, f"trajectory {self.trajectory_id} accepted", force=True)
        return {"accepted": True, "id": self.trajectory_id, "duration": trajectory.duration}

    def _accept_program(self, program: BeltProgram, digest: str, now: float) -> dict[str, Any]:
        """Start a belt program now, open loop (it replaces any running trajectory or program)."""
        self._uploads += 1
        self.trajectory = None
        self.trajectory_id = f"{self._uploads:04d}-{digest}"
        self.program = BeltRun(program, self.trajectory_id, now)
        self._t_start = now
        self._events.append(Event(
            now, "INFO", f"belt program {self.trajectory_id} accepted (open loop): {len(program)} samples, "
            f"{program.duration:.2f} s", "upload"))
        self._set_state(now, BridgeState.TRACKING, f"belt program {self.trajectory_id} accepted", force=True)
        return {"accepted": True, "id": self.trajectory_id, "duration": program.duration, "kind": "belts"}

    def upload(self, payload: bytes | str | dict[str, Any], now: float) -> dict[str, Any]:
        """Parse, validate and start a trajectory in one go (lockstep runs and tests): the JSON reply."""
        return self.accept_upload(self.prepare_upload(payload), now)

    def not_ready(self) -> str | None:
        """Why an upload would be refused right now (None: it would be accepted if valid)."""
        if self.state in (BridgeState.STOPPED, BridgeState.FAULT):
            return f"the vehicle is {self.state.name} ({self.reason}); send a reset command first"
        estimate = self._estimate
        if estimate is None:
            return "the vehicle is not ready: no state estimate yet"
        status = estimate.status
        if self._bus_error is not None:
            return f"the vehicle is not ready: CAN bus error ({self._bus_error})"
        if status.stale:
            return f"the vehicle is not ready: sensor(s) silent: {', '.join(status.stale)}"
        if not status.converged:
            return "the vehicle is not ready: the state estimator has not converged (waiting for sensors)"
        return None

    def command(self, payload: bytes | str | dict[str, Any], now: float) -> dict[str, Any]:
        """Handle {"command": "stop" | "estop" | "reset"}: the JSON reply."""
        try:
            data = payload if isinstance(payload, dict) else json.loads(payload)
        except ValueError as exc:
            return self._refuse_command(now, f"command payload is not valid JSON: {exc}")
        name = data.get("command") if isinstance(data, dict) else None
        if name not in COMMANDS:
            return self._refuse_command(
                now, f"command must be one of {', '.join(COMMANDS)} in {{\"command\": ...}}, got {name!r}")
        self._events.append(Event(now, "INFO", f"command {name}", "command"))
        if name in ("stop", "estop"):
            if self.state is not BridgeState.FAULT:
                self._set_state(now, BridgeState.STOPPED, f"{name} command")
                self._cmd = (0.0, 0.0, Mode.BRAKE)
        elif self.state is BridgeState.TRACKING:
            return self._refuse_command(now, "reset while TRACKING: send stop first")
        elif self.state is not BridgeState.IDLE:
            if self._estimate is not None and self._estimate.status.diverged:
                self.estimator.reset()
            self._crawler = None  # the next CrawlerStatus (10 Hz) says whether the crawler's fault persists
            self.trajectory = None
            self.program = None
            self.trajectory_id = None
            self._set_state(now, BridgeState.IDLE, "reset command")
            self._cmd = (0.0, 0.0, Mode.COAST)
        return {"accepted": True, "command": name, "state": self.state.name}

    def _refuse_command(self, now: float, error: str) -> dict[str, Any]:
        self._events.append(Event(now, "WARN", f"command refused: {error}", "refused"))
        return {"accepted": False, "error": error}

    # -- outputs for the shell -------------------------------------------------------------------

    def drain_events(self) -> tuple[list[Event], list[DesiredPath]]:
        """Events and accepted paths since the last call (for the recorder)."""
        events, paths = self._events, self._paths
        self._events, self._paths = [], []
        return events, paths

    @property
    def trajectory_start(self) -> float:
        """Vehicle time at which the current trajectory was accepted (its t = 0)."""
        return self._t_start

    @property
    def progress(self) -> float:
        """Fraction of the trajectory's (or belt program's) time elapsed (0..1; 1 once FINISHED)."""
        run = self.trajectory if self.program is None else self.program.program
        if run is None:
            return 0.0
        if self.state is BridgeState.FINISHED:
            return 1.0
        duration = run.duration
        return min(1.0, max(0.0, (self._t_last - self._t_start) / duration)) if duration > 0 else 1.0

    def status(self) -> dict[str, Any]:
        """The `status` message: the latest state change."""
        return {
            "t": self._changed_at, "state": self.state.name, "previous": self._previous_state.name,
            "reason": self.reason, "trajectory_id": self.trajectory_id,
            "warnings": list(self.senders.warnings),
        }

    def telemetry(self, now: float) -> dict[str, Any]:
        """The `telemetry` message (JSON-ready, never NaN)."""
        estimate = self._estimate
        pose = estimate.pose if estimate is not None else Pose2D(0.0, 0.0, 0.0)
        robot = self._robot
        measured = self._measured
        sphere = self._sphere()
        std = self._parameter_std()
        status = estimate.status if estimate is not None else None
        crawler = self._crawler
        left, right, mode = self._cmd
        return {
            "t": now,
            "state": self.state.name,
            "reason": self.reason,
            "trajectory_id": self.trajectory_id,
            "progress": self.progress,
            "ready": self.not_ready() is None,
            "x": _number(pose.x), "y": _number(pose.y), "theta": _number(pose.theta),
            "v_ox": _number(estimate.v_ox) if estimate else 0.0,
            "v_oy": _number(estimate.v_oy) if estimate else 0.0,
            "omega": _number(estimate.omega) if estimate else 0.0,
            "virtual": {
                "measured": (None if measured is None
                             else {"x": measured.x, "y": measured.y, "tread": measured.tread}),
                "predicted": {"x": robot.x, "y": robot.y, "tread": robot.tread},
                "predicted_std": None if std is None else {"x": std[0], "y": std[1], "tread": std[2]},
                "sphere": None if sphere is None else {"beta": sphere[0], "gamma": sphere[1]},
            },
            "error": (None if self._error is None
                      else {"x": self._error[0], "y": self._error[1], "theta": self._error[2]}),
            "cmd": {"left": left, "right": right, "mode": Mode(mode).name},
            "belt": {"left": self._belts[0], "right": self._belts[1]},
            "loop": {**self.timing.as_dict(), "latency_ms": 1e3 * (self.latency_s or 0.0)},
            "estimator": None if status is None else {
                "converged": status.converged, "diverged": status.diverged, "stale": list(status.stale),
                "rejected": dict(status.rejected),
                "noise_scale": {name: round(v, 2) for name, v in status.noise_scale.items()},
            },
            "crawler": None if crawler is None else {
                "state": crawler.state.name, "faults": crawler.faults,
                "battery_voltage": crawler.battery_voltage, "rejected_commands": crawler.rejected_commands,
            },
            "frames": dict(self.frames),
            "gaps": self.gaps.as_dict(),
            "warnings": list(self.senders.warnings),
            "strategy": self.strategy.name,
            "program": None if self.program is None else self.program.telemetry(now),
        }
