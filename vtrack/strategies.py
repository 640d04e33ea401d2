"""The benchmark's named controllers: each is a source of virtual-robot parameters plus a controller.

- naive: Kanayama on the vehicle centre with the physical gauge, VirtualRobot(0, 0, gauge) (an
  ideal differential drive, what a plain diff-drive stack does).
- pure-pursuit: Nav2-style regulated pure pursuit on the vehicle centre (ignores the parameters).
- fixed: the virtual robot with constant parameters identified from a calibration run
  (`identify_fixed_robot`), or, given a calibration's per-radius table (`RadiusTable`, from
  `vtrack calibrate`), the table interpolated at the turning radius the belts command.
- ekf-icr: the parameters tracked online by the track-ICR EKF of Pentzer et al. 2014.
- predicted: the paper's method, sphere projection and AR prediction (Section 4).
- oracle: the simulator's true instantaneous parameters (`OracleParameters.set_truth`), the limit
  of the approach.

Every source but naive's also tracks the lateral drift (`DriftFilter`), which its controller crabs
against through the drift extension of paper Eq. 11 (`vtrack.virtual_trajectory.altered_heading`).
"""

from __future__ import annotations

import bisect
import contextlib
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from vtrack.controllers import Controller, VirtualRobotController
from vtrack.errors import VtrackError, require_positive
from vtrack.icr_ekf import IcrEkf, IcrEkfConfig
from vtrack.kanayama import DEFAULT_GAINS, KanayamaGains
from vtrack.kinematics import Motion, UnobservableError, VirtualRobot, virtual_robot
from vtrack.plan_model import belt_curvature, plan_point
from vtrack.prediction import PredictorConfig, SphereArPredictor
from vtrack.pure_pursuit import RegulatedPurePursuit
from vtrack.trajectory import Trajectory
from vtrack.vehicle import DEFAULT_VEHICLE, VehicleParams

STRATEGY_NAMES = ("naive", "pure-pursuit", "fixed", "ekf-icr", "predicted", "oracle")


DRIFT_TIME_CONSTANT_S = 0.5
"""Low-pass time constant of the drift estimate (s): 50 cycles average the estimator's noise on v_oy."""
DRIFT_BOUND = 0.1
"""Largest lateral drift (m/s) a source reports: a third of the scenarios' cruise speed."""
DRIFT_MIN_SPEED = 0.05
"""Forward speed (m/s) below which the drift is not trusted (reported as 0 and forgotten)."""


class ParameterSource(Protocol):
    """Where a strategy's virtual robot comes from, fed once per control cycle with the measured motion."""

    def update(self, motion: Motion) -> VirtualRobot:
        """The virtual robot to control with this cycle."""
        ...

    def drift(self) -> float:
        """Lateral drift v_drift (m/s) of the vehicle centre not explained by rotation about the virtual
        centre, for the drift extension of paper Eq. 11; 0 for a source that does not track it."""
        ...

    def reset(self) -> None:
        """Forget per-run state."""
        ...


class DriftFilter:
    """v_drift = v_oy + x_o' omega, low-pass filtered, bounded, and trusted only while moving forward.

    The extension of paper Eq. 11 (`altered_heading`) needs it: on a lateral slope the body slides
    downhill at omega ~ 0, where the virtual centre runs off to infinity and x_o' omega cannot
    describe the sideways motion; what rotation about the (bounded) x_o' does not explain is drift.
    """

    def __init__(self, time_constant: float = DRIFT_TIME_CONSTANT_S, bound: float = DRIFT_BOUND,
                 min_speed: float = DRIFT_MIN_SPEED) -> None:
        require_positive("drift filter", {"time_constant": time_constant, "bound": bound,
                                          "min_speed": min_speed})
        self.time_constant = time_constant
        self.bound = bound
        self.min_speed = min_speed
        self.reset()

    @property
    def value(self) -> float:
        """The current drift estimate (m/s), within +-bound."""
        return self._value

    def update(self, motion: Motion, x_o: float) -> float:
        """Feed one cycle's measured motion and the x_o' (m) controlled with; return the estimate."""
        if motion.v_ox < self.min_speed:
            self.reset()
            return 0.0
        raw = motion.v_oy + x_o * motion.omega
        last = self._t
        self._t = motion.t
        if last is None or motion.t <= last:
            return self._value
        gain = -math.expm1(-(motion.t - last) / self.time_constant)
        self._filtered += gain * (raw - self._filtered)
        self._value = min(self.bound, max(-self.bound, self._filtered))
        return self._value

    def reset(self) -> None:
        self._t: float | None = None
        self._filtered = 0.0
        self._value = 0.0


class _DriftTracking:
    """The drift half of a parameter source: an optional DriftFilter fed each cycle with the x_o' the
    controller uses (clipped to `x_bound` as the controller clips it); drift() is 0 without one."""

    def __init__(self, drift: DriftFilter | None, x_bound: float) -> None:
        self._drift = drift
        self._x_bound = x_bound

    def _track(self, motion: Motion, robot: VirtualRobot) -> VirtualRobot:
        """Feed the drift filter with this cycle's motion and robot; return the robot."""
        if self._drift is not None:
            self._drift.update(motion, self._controlled_x(robot))
        return robot

    def _controlled_x(self, robot: VirtualRobot) -> float:
        """The robot's x_o' as the controller uses it, clipped to `x_bound`."""
        return min(self._x_bound, max(-self._x_bound, robot.x))

    def drift(self) -> float:
        return 0.0 if self._drift is None else self._drift.value

    def reset(self) -> None:
        if self._drift is not None:
            self._drift.reset()


class FixedParameters(_DriftTracking):
    """A constant virtual robot ("naive" with the gauge robot and no drift, "fixed" with a calibrated one).

    drift: a DriftFilter to track the lateral drift with (None: drift() is 0); x_bound clips the x_o'
    it uses as the controller does.
    """

    def __init__(self, robot: VirtualRobot, drift: DriftFilter | None = None, *,
                 x_bound: float = math.inf) -> None:
        if robot.tread <= 0.0:
            raise VtrackError(f"a fixed virtual robot needs a tread > 0 to steer, got {robot.tread!r} m")
        super().__init__(drift, x_bound)
        self.robot = robot

    def update(self, motion: Motion) -> VirtualRobot:
        return self._track(motion, self.robot)


DIRECTIONS = ("ccw", "cw")
TABLE_MIN_SPEED = 0.02
"""Mean belt speed (m/s) below which the belts command no turning radius: the table holds its last."""


@dataclass(frozen=True, slots=True)
class RadiusTable:
    """Virtual robots measured on circles at belt-commanded turning radii, by signed curvature.

    A circle of radius R counter-clockwise is curvature +1/R, clockwise -1/R, as the belts command it
    for a no-slip differential drive of the physical gauge B: kappa = 2 (v_r - v_l) / (B (v_r + v_l)).
    `at(kappa)` interpolates linearly between the measured curvatures (through straight driving,
    kappa = 0, between the two directions' widest circles) and holds the end values beyond them.
    """

    curvatures: tuple[float, ...]
    robots: tuple[VirtualRobot, ...]

    def __post_init__(self) -> None:
        if not self.curvatures or len(self.curvatures) != len(self.robots):
            raise VtrackError("a radius table needs one virtual robot per curvature, and at least one")
        if any(b <= a for a, b in zip(self.curvatures, self.curvatures[1:], strict=False)):
            raise VtrackError(f"radius table curvatures must be distinct and sorted, got {self.curvatures}")
        if any(r.tread <= 0.0 for r in self.robots):
            raise VtrackError("every virtual robot of a radius table needs a tread > 0")

    @classmethod
    def from_rows(cls, rows: Iterable[tuple[float, str, VirtualRobot]],
                  where: str = "radius table") -> RadiusTable:
        """From (radius_m > 0, "ccw" | "cw", robot with tread > 0) rows in any order, each circle once.

        The one check of a table's rows: a VtrackError names the row and key as `where`[i].key.
        """
        entries = []
        rows_of: dict[float, int] = {}
        for i, (radius, direction, robot) in enumerate(rows):
            row = f"{where}[{i}]"
            if not (math.isfinite(radius) and radius > 0.0):
                raise VtrackError(f"{row}.radius_m must be finite and > 0, got {radius!r}")
            if direction not in DIRECTIONS:
                raise VtrackError(f"{row}.direction must be \"ccw\" or \"cw\", got {direction!r}")
            if not robot.tread > 0.0:
                raise VtrackError(f"{row}.tread must be > 0, got {robot.tread!r}")
            curvature = (1.0 if direction == "ccw" else -1.0) / radius
            if curvature in rows_of:
                raise VtrackError(f"{row} repeats the circle of {where}[{rows_of[curvature]}] "
                                  f"({radius!r} m {direction})")
            rows_of[curvature] = i
            entries.append((curvature, robot))
        entries.sort(key=lambda entry: entry[0])
        return cls(tuple(k for k, _ in entries), tuple(r for _, r in entries))

    def at(self, curvature: float) -> VirtualRobot:
        """The virtual robot at a commanded curvature (1/m, counter-clockwise positive)."""
        ks, robots = self.curvatures, self.robots
        if curvature <= ks[0]:
            return robots[0]
        if curvature >= ks[-1]:
            return robots[-1]
        i = bisect.bisect_right(ks, curvature)
        f = (curvature - ks[i - 1]) / (ks[i] - ks[i - 1])
        a, b = robots[i - 1], robots[i]
        return VirtualRobot(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.tread + f * (b.tread - a.tread))

    def by_path_curvature(self, gauge: float) -> Callable[[float], VirtualRobot]:
        """The table as a function of the path curvature omega / V of the virtual centre that a turn at
        belt curvature kappa_b = 2 (v_r - v_l) / (B (v_r + v_l)) drives: omega / V = kappa_b B / T' (Eq. 5);
        the plan model's seed (issue 22). Two fixed-point steps of kappa_b = kappa T' / B."""

        def at(kappa: float) -> VirtualRobot:
            robot = self.at(0.0)
            for _ in range(2):
                robot = self.at(kappa * robot.tread / gauge)
            return robot

        return at


class TableParameters(_DriftTracking):
    """"fixed" with a calibration's RadiusTable: the robot at the curvature the measured belts command."""

    def __init__(self, table: RadiusTable, gauge: float, drift: DriftFilter | None = None, *,
                 x_bound: float = math.inf) -> None:
        super().__init__(drift, x_bound)
        self.table = table
        self._gauge = gauge
        self.reset()

    def update(self, motion: Motion) -> VirtualRobot:
        mean = 0.5 * (motion.v_r + motion.v_l)
        if abs(mean) >= TABLE_MIN_SPEED:
            self._robot = self.table.at(belt_curvature(motion.v_r, motion.v_l, self._gauge))
        return self._track(motion, self._robot)

    def reset(self) -> None:
        self._robot = self.table.at(0.0)
        super().reset()


class PredictedParameters(_DriftTracking):
    """The paper's prediction (Section 4); `predictor.sphere` is there for logging."""

    def __init__(self, predictor: SphereArPredictor, drift: DriftFilter | None = None) -> None:
        super().__init__(drift, predictor.config.x_bound)
        self.predictor = predictor

    def update(self, motion: Motion) -> VirtualRobot:
        return self._track(motion, self.predictor.update(motion))

    def set_plan(self, trajectory: Trajectory | None, t: float = 0.0) -> None:
        """The desired trajectory being tracked and its time this cycle (None: not tracking), for the
        predictor's plan model (issue 22); on the belts' curvature with plan_feedforward, with the virtual
        target the controller steers the predicted robot to (its x_o' clipped as the controller clips it)."""
        cfg = self.predictor.config
        if trajectory is None or not cfg.plan_model:
            self.predictor.set_plan(None)
            return
        centre = None
        if cfg.plan_regressor == "belts" and cfg.plan_feedforward:
            robot = self.predictor.predicted
            centre = (self._controlled_x(robot), robot.y)
        plan = plan_point(trajectory, t, cfg.plan_lead_s, cfg.plan_delay_s, centre, self.drift())
        self.predictor.set_plan(plan)

    def reset(self) -> None:
        self.predictor.reset()
        super().reset()


class IcrEkfParameters(_DriftTracking):
    """The track-ICR EKF of Pentzer et al. (2014)."""

    def __init__(self, ekf: IcrEkf, drift: DriftFilter | None = None) -> None:
        super().__init__(drift, math.inf)
        self.ekf = ekf

    def update(self, motion: Motion) -> VirtualRobot:
        return self._track(motion, self.ekf.update(motion))

    def reset(self) -> None:
        self.ekf.reset()
        super().reset()


class OracleParameters(_DriftTracking):
    """The true instantaneous virtual robot, handed in by the simulation through `set_true_motion`
    (or directly, already computed, through `set_truth`).

    Eq. 6 applied to the true motion runs off to infinity as w -> 0, so the truth is clipped to
    the same bounds the estimating sources use (|x|, |y| <= the bounds, T' within tread_bounds):
    the controller needs T' > 0. Until the first truth arrives it returns `initial`.

    Drift: with `set_true_motion` (the simulator's true body motion, each cycle) drift() is the true
    v_oy + x_o' omega with the clipped true x_o', bounded like a DriftFilter's; until then the optional
    DriftFilter estimates it from the measured motion with the true x_o'.
    """

    def __init__(self, initial: VirtualRobot | None = None, *, x_bound: float = 0.5, y_bound: float = 0.5,
                 tread_bounds: tuple[float, float] = (0.15, 1.5), drift: DriftFilter | None = None) -> None:
        low, high = tread_bounds
        if not (x_bound > 0.0 and y_bound > 0.0 and 0.0 < low < high):
            raise VtrackError(f"oracle bounds must be > 0 with 0 < min tread < max tread, got "
                              f"x_bound={x_bound!r}, y_bound={y_bound!r}, tread_bounds={tread_bounds!r}")
        self._initial = initial or VirtualRobot(0.0, 0.0, DEFAULT_VEHICLE.gauge)
        super().__init__(drift, math.inf)
        self._bounds = (x_bound, y_bound, low, high)
        self._truth = self._initial
        self._true_drift: float | None = None

    @property
    def truth(self) -> VirtualRobot:
        return self._truth

    def set_truth(self, robot: VirtualRobot) -> None:
        """The simulator's true virtual robot this cycle (Eq. 6 of the true motion)."""
        x_bound, y_bound, low, high = self._bounds
        self._truth = VirtualRobot(min(x_bound, max(-x_bound, robot.x)), min(y_bound, max(-y_bound, robot.y)),
                                   min(high, max(low, robot.tread)))

    def set_true_motion(self, motion: Motion) -> None:
        """The simulator's true body motion this cycle: the true virtual robot (paper Eq. 6 of it, the
        last one kept while the motion does not turn) and, from now on, the true drift."""
        with contextlib.suppress(UnobservableError):  # not turning: centre at infinity, keep the last
            self.set_truth(virtual_robot(motion.v_ox, motion.v_oy, motion.omega, motion.v_r, motion.v_l))
        bound = DRIFT_BOUND if self._drift is None else self._drift.bound
        raw = motion.v_oy + self._truth.x * motion.omega
        self._true_drift = min(bound, max(-bound, raw)) if motion.v_ox >= DRIFT_MIN_SPEED else 0.0

    def update(self, motion: Motion) -> VirtualRobot:
        return self._track(motion, self._truth)

    def drift(self) -> float:
        return self._true_drift if self._true_drift is not None else super().drift()

    def reset(self) -> None:
        self._truth = self._initial
        self._true_drift = None
        super().reset()


@dataclass
class Strategy:
    """A named controller: parameter source + controller, reset together."""

    name: str
    source: ParameterSource
    controller: Controller

    def reset(self) -> None:
        self.source.reset()
        self.controller.reset()


def make_strategy(name: str, vehicle: VehicleParams, *, fixed_robot: VirtualRobot | None = None,
                  predictor: PredictorConfig | None = None, gains: KanayamaGains | None = None,
                  drift: bool = True, table: RadiusTable | None = None) -> Strategy:
    """The benchmark's controller `name` (one of STRATEGY_NAMES) for `vehicle`.

    fixed_robot is required by "fixed" (and "predicted" starts from it with predictor.calibrated_prior);
    a calibration's `table` replaces it for "fixed" (interpolated by the commanded turning radius) and is
    the prior of "ekf-icr" and "predicted" (its robot for straight driving, in place of the gauge's);
    predictor configures "predicted";
    gains the Kanayama law of every strategy except "pure-pursuit". With drift (default) the
    virtual-robot strategies (fixed, ekf-icr, predicted, oracle) crab against their source's lateral
    drift (the extension of paper Eq. 11); naive stays the ideal differential drive, pure pursuit
    geometric.
    """
    if name not in STRATEGY_NAMES:
        raise VtrackError(f"unknown strategy {name!r}; valid: {', '.join(STRATEGY_NAMES)}")
    gauge_robot = VirtualRobot(0.0, 0.0, vehicle.gauge)
    prior = gauge_robot if table is None else table.at(0.0)
    bounds = parameter_bounds(vehicle)
    tracker = DriftFilter() if drift and name not in ("naive", "pure-pursuit") else None
    source: ParameterSource
    if name in ("naive", "pure-pursuit"):
        source = FixedParameters(gauge_robot)
    elif name == "fixed" and table is not None:
        source = TableParameters(table, vehicle.gauge, tracker, x_bound=bounds["x_bound"])
    elif name == "fixed":
        if fixed_robot is None:
            raise VtrackError("strategy 'fixed' needs fixed_robot: identify it from a calibration run "
                              "with vtrack.strategies.identify_fixed_robot")
        source = FixedParameters(fixed_robot, tracker, x_bound=bounds["x_bound"])
    elif name == "ekf-icr":
        source = IcrEkfParameters(IcrEkf(prior, IcrEkfConfig(**bounds)), tracker)
    elif name == "predicted":
        config = predictor or PredictorConfig(**bounds)
        start = fixed_robot if config.calibrated_prior and fixed_robot is not None else prior
        seed = (None if table is None else table.at if config.plan_regressor == "belts"
                else table.by_path_curvature(vehicle.gauge))
        sphere_ar = SphereArPredictor(config, start, seed=seed, gauge=vehicle.gauge)
        source = PredictedParameters(sphere_ar, tracker)
    else:
        source = OracleParameters(gauge_robot, **bounds, drift=tracker)
    controller: Controller
    if name == "pure-pursuit":
        controller = RegulatedPurePursuit(vehicle)
    else:
        controller = VirtualRobotController(gains or DEFAULT_GAINS, vehicle,
                                            drift=None if tracker is None else source.drift)
    return Strategy(name, source, controller)


def parameter_bounds(vehicle: VehicleParams) -> dict[str, Any]:
    """Where a virtual robot of `vehicle` can plausibly be while turning; every online source clips to it.

    x_o': within the track contact (half its length, the controller's default x_o' bound: quasi-static
    friction keeps the centre of rotation over the contact); y_o': a gauge either side; T': 0.6 to 6
    gauges (turning on firm ground expands it 1.1-2.5 times).
    """
    return {"x_bound": 0.5 * vehicle.track_length, "y_bound": vehicle.gauge,
            "tread_bounds": (0.6 * vehicle.gauge, 6.0 * vehicle.gauge)}


def identify_fixed_robot(motions: Iterable[Motion], *, omega_min: float = 0.05) -> VirtualRobot:
    """Constant virtual robot that best explains a calibration run's measured motion (paper Eq. 6).

    Eq. 6 as linear equations in the parameters, v_oy = -x_o' w, v_ox - (v_r + v_l)/2 = y_o' w,
    v_r - v_l = T' w, solved by least squares over the samples with |w| >= omega_min, e.g.
    x_o' = -sum(v_oy w) / sum(w^2): each sample weighs by its information w^2, so nearly straight
    samples, where Eq. 6 divides by ~0, barely count.
    """
    if not (math.isfinite(omega_min) and omega_min > 0.0):
        raise VtrackError(f"omega_min must be finite and > 0, got {omega_min!r}")
    sxx = sxy = sxt = sww = 0.0
    used = 0
    for m in motions:
        w = m.omega
        if abs(w) < omega_min:
            continue
        used += 1
        sww += w * w
        sxx -= m.v_oy * w
        sxy += (m.v_ox - 0.5 * (m.v_r + m.v_l)) * w
        sxt += (m.v_r - m.v_l) * w
    if used < 3:
        raise VtrackError(f"calibration run has {used} samples turning at |omega| >= {omega_min} rad/s; "
                          f"at least 3 are needed to identify the virtual robot")
    tread = sxt / sww
    if tread <= 0.0:
        raise VtrackError(f"calibration run gives a virtual tread of {tread:.3f} m <= 0: the body turned "
                          f"against the belts; use a run on level ground with real turns")
    return VirtualRobot(sxx / sww, sxy / sww, tread)
