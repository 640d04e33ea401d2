"""Prediction of the virtual robot a few control steps ahead (paper Section 4).

Each cycle the measured motion gives the homogeneous vector h (Eq. 19); its point on the unit
sphere, kept continuous across antipodes, gives longitude and latitude (beta, gamma), and each is
predicted `horizon_steps` ahead by an online AR model, then turned back into (x_o', y_o') by
Eq. 21. The models are AR models of the increments (vtrack.ar.IntegratedAR): they do not care
where an unwrapped longitude sits, extrapolate ramps and hold when untrained.

The tread T' = (v_r - v_l)/w is singular at w = 0 like the centre. It is predicted as the angle
phi = atan2(w, v_r - v_l), taken modulo pi (the pair (v_r - v_l, w) and its negative give the
same T') and unwrapped, so T' = cot(phi) is continuous through a change of turning direction;
phi is fed only while |w| >= omega_min, where the ratio is measurable.

No information, no update: while |h| < min_information (standstill, straight driving without
slip) the sphere models are not fed and the last prediction is held; near the chart's pole
(pure sideways sliding) only the longitude is held. After a pause a model restarts its series
so the gap is not mistaken for a step. Every output is finite and within the configured bounds.

Straight driving with slip is held too (hold_while_straight, default): there h is informative,
the centre really is far out (y_o' = -slip/w), but that describes a straight motion where the
parameters hardly act, and the controller would carry it into the next turn, where Eq. 14's
V_o'd = V cos(alpha) - w_o'd y_o' turns a centre 0.5 m out into reversed belts. In lockstep with
the simulator (square scenario, packed dirt, 0.2 m corners at 0.4 m/s) feeding those samples gave
5.5 cm RMS (22 cm max) against 1.7 cm for the oracle with the first corners (0.1 m clothoids), and
0.98 cm (3.4 cm max) against 0.63 cm holding them (oracle 0.60 cm) with the current yaw-acceleration
limited ones (seeds 0-4); holding them tracks the oracle.

The plan model (plan_model, issue 22, docs/benchmark.md): a model of the parameters as a function of the
belts' curvature (or the desired trajectory's, plan_regressor), learnt online from Eq. 6's linear form
(vtrack.plan_model). By default (plan_combine "fusion") the paper's predictor runs as without it and each
parameter is the two's inverse-variance mean, with the model taken at the curvature the coming command
asks for, recomputed every cycle, so a corner's parameters are there when the plan asks for the corner.
The first draft's ARX form (the sphere-AR series as the residuals about the model) stays as "residual".
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from dataclasses import dataclass

from vtrack.ar import IntegratedAR
from vtrack.covariance_matching import matched_noise_scale
from vtrack.errors import VtrackError, require_positive
from vtrack.kinematics import Motion, UnobservableError, VirtualRobot, eq6_covariance, virtual_robot
from vtrack.plan_model import (
    BELT_KNOTS,
    KNOTS,
    MIN_SPEED,
    PlanModel,
    PlanPoint,
    Seed,
    belt_curvature,
    commanded_belt_curvature,
)
from vtrack.sphere import SphereTrack, homogeneous, reconstruct, to_lonlat

PLAN_REGRESSORS = ("path", "belts")
PLAN_COMBINES = ("fusion", "residual", "alone")


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    """Settings of SphereArPredictor (SI units; steps are calls to `update`, one per control cycle).

    min_information is a bound on |h| = |w| * sqrt(1 + x_o'^2 + y_o'^2) in mixed units
    (m/s for the slip components, rad/s for w), above the noise of the estimated velocities; while
    hold_while_straight is on, |h| >= |w| >= omega_min already implies it.
    """

    order: int = 3
    forgetting: float = 0.99  # effective window 1/(1 - 0.99) = 100 samples = 1 s at 100 Hz
    horizon_steps: int = 1
    min_information: float = 0.02
    x_bound: float = 0.5
    y_bound: float = 0.5
    tread_bounds: tuple[float, float] = (0.15, 1.5)
    omega_min: float = 0.05
    pole_margin: float = math.radians(5.0)  # hold beta within this angle of the chart's pole
    hold_while_straight: bool = True  # feed the sphere only while |w| >= omega_min (module doc)
    # Information-weighted level filter (LevelFilter; level_noise 0 turns it off, the raw samples then
    # go to the AR models as they are):
    level_noise: float = 0.005  # sigma of the components of h and of (v_r - v_l, w), m/s or rad/s
    level_drift: float = 0.001  # sigma of the true level's change per step (a random walk), rad
    gate_sigma: float = 4.0  # innovations beyond this many sigma are refused (0: no gate)
    gate_max_refused: int = 10  # so many refused in a row: the level restarts at the sample
    # The level filter learns its samples' noise (covariance matching, LevelFilter): up to this many times
    # level_noise (1: the configured noise only), over an exponential window of so many samples:
    noise_scale_max: float = 20.0
    noise_window: float = 100.0
    # After a pause (straight driving) the level is kept and its std grows to at least this (rad), so the
    # next turn starts from the last one's level; inf: the next sample restarts the level.
    restart_std: float = 0.03
    # One level per turning direction (sign of w): the next left turn starts from the last left turn's
    # level (y_o' changes sign with the turn on most grounds, so one level would step at every reversal).
    level_per_direction: bool = True
    # The plan model's knots of a turning direction not driven yet are the other direction's, mirrored
    # (y_o' -> -y_o'), instead of the initial robot's: at a symmetric crawler's first reversal the fusion
    # leans on the plan model (the new direction's level has only its first, poor samples) and read x_o'
    # 0 off the seed (docs/benchmark.md, row 47).
    mirror_unseen_direction: bool = True
    # Fading when the level lags (LevelFilter): the mean normalised innovation over an exponential window
    # of so many samples (0: off) beyond 3 sigma of white noise's widens the level's variance.
    fade_window: float = 0.0
    # A level linear in |w| (LevelFilter's slope): the slope's prior std, rad per rad/s (0: a constant level).
    # With the plan model fused, 0.03-0.1 measure alike and better than 0 (docs/benchmark.md, rows 42-44).
    level_slope_std: float = 0.05
    calibrated_prior: bool = False  # start from the configured [fixed] robot instead of the gauge robot
    # The plan model (vtrack.plan_model, issue 22): the parameters as a function of the curvature the
    # coming command asks for, learnt online, fused with the paper's prediction (docs/benchmark.md).
    plan_model: bool = True
    plan_forgetting: float = 0.998  # effective window 500 turning samples = 5 s at 100 Hz
    plan_prior_std: float = 0.05  # m, the seed's std at each knot (gauge robot, or the radius table)
    plan_lead_s: float = 0.0  # the controller's parameters are for the plan this far ahead (s)
    # The measured motion follows the belts this late (the estimator's lag; the plan: and the drives') (s);
    # of 0, 0.02, 0.03, 0.05 and 0.1, 0.03 measured best over both suites (docs/benchmark.md).
    plan_delay_s: float = 0.03
    # How the plan model and the paper's predictor combine: "fusion", the paper's predictor runs as
    # without the plan model and each parameter is the two's inverse-variance mean (the level filters'
    # std, the plan model's at the curvature ahead), so the plan model leads where it explains the
    # measurements and fades where it does not; "residual", the sphere-AR models follow the measurement's
    # residual about the plan model (an ARX form); "alone", the plan model's robot alone.
    plan_combine: str = "fusion"
    plan_tread: bool = True  # the plan model gives T' too (False: T' from its AR model alone)
    # What the plan model's curvature is: "path", the desired trajectory's (learnt at the plan's curvature
    # plan_delay_s ago); "belts", the belts' (learnt at the measured belts' kappa_b, predicted at the
    # kappa_b the coming command asks for), the radius table's coordinate.
    plan_regressor: str = "belts"
    # On the belts' curvature, the kappa_b ahead is the controller's feed-forward: Eq. 18's belts for the
    # virtual target (Eqs. 11-14) of the predicted robot, as PredictedParameters.set_plan works it out (the
    # centre's offset and d(alpha)/dt move it 10-15 % on the figure-eight); False: kappa T' / B.
    plan_feedforward: bool = True
    # Weigh each sample by the estimator's covariance carried through Eq. 6 (False: level_noise / |w|)
    eq6_covariance: bool = True
    belt_noise: float = 0.002  # m/s, std of a measured belt speed (the encoders), for Eq. 6's covariance

    def __post_init__(self) -> None:
        if not isinstance(self.order, int) or self.order < 1:
            raise VtrackError(f"predictor order must be an integer >= 1, got {self.order!r}")
        if not (0.0 < self.forgetting <= 1.0):
            raise VtrackError(f"predictor forgetting must lie in (0, 1], got {self.forgetting!r}")
        if not isinstance(self.horizon_steps, int) or self.horizon_steps < 0:
            raise VtrackError(f"predictor horizon_steps must be an integer >= 0, got {self.horizon_steps!r}")
        require_positive("predictor", {name: getattr(self, name) for name in (
            "min_information", "x_bound", "y_bound", "omega_min", "level_drift", "plan_prior_std",
            "belt_noise")})
        for name, valid in (("plan_regressor", PLAN_REGRESSORS), ("plan_combine", PLAN_COMBINES)):
            if getattr(self, name) not in valid:
                raise VtrackError(f"predictor {name} must be one of {', '.join(valid)}, "
                                  f"got {getattr(self, name)!r}")
        if not (0.0 < self.plan_forgetting <= 1.0):
            raise VtrackError(f"predictor plan_forgetting must lie in (0, 1], got {self.plan_forgetting!r}")
        for name in ("plan_lead_s", "plan_delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 2.0):
                raise VtrackError(f"predictor {name} must lie in [0, 2] s, got {value!r}")
        if not (math.isfinite(self.noise_scale_max) and self.noise_scale_max >= 1.0
                and math.isfinite(self.noise_window) and self.noise_window >= 1.0):
            raise VtrackError(f"predictor noise_scale_max and noise_window must be finite and >= 1, got "
                              f"{self.noise_scale_max!r} and {self.noise_window!r}")
        if not (math.isfinite(self.fade_window) and (self.fade_window == 0.0 or self.fade_window >= 1.0)):
            raise VtrackError(f"predictor fade_window must be 0 (off) or >= 1, got {self.fade_window!r}")
        if not (self.restart_std > 0.0):
            raise VtrackError(f"predictor restart_std must be > 0 (inf: restart at the next sample), "
                              f"got {self.restart_std!r}")
        for name in ("level_noise", "gate_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise VtrackError(f"predictor {name} must be finite and >= 0, got {value!r}")
        if not isinstance(self.gate_max_refused, int) or self.gate_max_refused < 1:
            raise VtrackError(f"predictor gate_max_refused must be an integer >= 1, "
                              f"got {self.gate_max_refused!r}")
        low, high = self.tread_bounds
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low < high):
            raise VtrackError(f"predictor tread_bounds must satisfy 0 < min < max, got {self.tread_bounds!r}")
        if not (0.0 <= self.pole_margin < math.pi / 2):
            raise VtrackError(f"predictor pole_margin must lie in [0, pi/2), got {self.pole_margin!r}")


def tread_angle(v_r: float, v_l: float, omega: float) -> float:
    """phi = atan2(w, v_r - v_l), so that T' = cot(phi) (paper Eq. 6's T' = (v_r - v_l)/w)."""
    return math.atan2(omega, v_r - v_l)


def tread_from_angle(phi: float, bounds: tuple[float, float]) -> float:
    """T' = cot(phi) clipped to bounds (never inf or NaN); a negative T' gives the minimum."""
    low, high = bounds
    s, c = math.sin(phi), math.cos(phi)
    if s < 0.0:  # cot has period pi: use the representative with sin(phi) >= 0
        s, c = -s, -c
    if c >= high * s:
        return high
    if c <= low * s:
        return low
    return c / s


LAG_WINDOW = 10.0
"""Samples over which LevelFilter averages its innovations to tell a lagging level (a persistent mean)
from noise (the spread about it)."""


class LevelFilter:
    """One predicted coordinate's level, filtered with each sample weighted by its information.

    A coordinate measured through paper Eq. 6 is a ratio whose denominator is the motion's size: on
    the sphere (Eqs. 19-20) a component error sigma of h moves the point by about sigma / |h|, so a
    sample taken while turning slowly (0.1-0.2 rad/s: 3 cm RMS error of x_o' in the robustness suite,
    against 0.4 cm above 0.8 rad/s) is worth little. A scalar Kalman filter, the level a random walk of
    `drift` per step and each sample's variance lambda (noise / information)^2, lets each sample count
    by its information; the AR model then predicts from the filtered level, not from the newest,
    noisiest sample. (The AR model's own one-step increment as the process model was measured too: fed
    back through the filtered series it overshot, doubling the x_o' error.) Innovations beyond `gate`
    sigma are refused, unless `max_refused` come in a row: then the level has moved (new ground) and
    restarts at the sample.

    The noise is learnt (`scale_max` > 1): the velocities Eq. 6 divides come from the state estimator,
    whose errors grow far more than its sensors' (v_oy 2.6 mm/s RMS at the simulator's default noise,
    40-100 mm/s at 4x, robustness suite r14 and r16). lambda in [1, scale_max^2] is estimated by
    covariance matching of the innovations as the estimator does for its sensors (vtrack.estimation:
    q = (y^2 - p) / r_configured, y^2 winsorised at the gate, averaged over `window` samples weighted by
    r / (p + r)), refused samples included, so a filter told 5 mm/s learns that it gets 60. Unlike the
    estimator's, y is the innovation less its mean over the last LAG_WINDOW samples: a step of the level
    (new ground) gives innovations of one sign, which are refused and restart the level, instead of
    being learnt as noise and followed slowly (measured: suite seed 0, / ekf-icr worst 1.14 -> 1.08).

    With `slope_std` > 0 the level is linear in u = |w| (a second state, its slope, a random walk of
    `drift` per step from a prior of std slope_std): the parameters change with the turning radius
    (issue 12, Deliver 1), so a constant level lags through each corner of a square.

    `restart` (a pause: straight driving between two turns) keeps the level and widens its std to
    `restart_std`: the next turn starts from the last one's level instead of from its first sample, the
    least informative one (taken as |w| crosses omega_min); inf restarts at that sample.
    """

    def __init__(self, noise: float, drift: float, gate: float, max_refused: int, *,
                 scale_max: float = 1.0, window: float = 100.0, restart_std: float = math.inf,
                 fade_window: float = 0.0, slope_std: float = 0.0) -> None:
        self._r = noise * noise
        self._q = drift * drift
        self._gate2 = gate * gate
        self._max_refused = max_refused
        self._scale_max = scale_max * scale_max
        self._alpha = 1.0 / window
        self._winsor = self._gate2 if self._gate2 > 0.0 else 16.0
        self._gate_nu = math.sqrt(self._winsor)
        self._restart_p = restart_std * restart_std
        self._fade_alpha = 1.0 / fade_window if fade_window > 0.0 else 0.0
        # white normalised innovations: their exponential mean has variance alpha / (2 - alpha)
        self._fade_limit = 9.0 * self._fade_alpha / (2.0 - self._fade_alpha)
        self._slope_p = slope_std * slope_std
        self._qb = self._q if slope_std > 0.0 else 0.0
        self.level: float | None = None
        self._p = 0.0
        self._b = self._p12 = self._p22 = 0.0
        self._u = 0.0
        self._refused = 0
        self._scale = self._scale_mean = 1.0
        self._nu_mean = self._y_mean = 0.0

    def restart(self) -> None:
        """A pause of the series: keep the level, widen its variance (to inf: restart at the next sample)."""
        self._p = max(self._p, self._restart_p)

    def reset(self) -> None:
        self.level = None
        self._refused = 0
        self._scale = self._scale_mean = 1.0
        self._nu_mean = self._y_mean = 0.0

    @property
    def std(self) -> float:
        """Standard deviation of the filtered level (inf before the first sample)."""
        if self.level is None:
            return math.inf
        u = self._u
        return math.sqrt(max(self._p + 2.0 * u * self._p12 + u * u * self._p22, 0.0))

    @property
    def noise_scale(self) -> float:
        """The learnt noise's standard deviation over the configured one (1 when not learning)."""
        return math.sqrt(self._scale)

    def update(self, z: float, information: float, u: float = 0.0) -> float:
        """Feed sample z with its information (|h|, or |(v_r - v_l, w)| for the tread angle); return
        the filtered level."""
        r_nominal = self._r / max(information * information, 1e-12)
        r = r_nominal * self._scale
        level = self.level
        self._u = u
        if level is None or math.isinf(self._p):
            if level is None:
                self._b, self._p12, self._p22 = 0.0, 0.0, self._slope_p
                self.level, self._p, self._refused = z, r, 0
            else:
                self.level, self._p, self._p12, self._refused = z - self._b * u, r, 0.0, 0
            return z
        b = self._b
        prior = level + b * u
        p11, p12, p22 = self._p + self._q, self._p12, self._p22 + self._qb
        hp1, hp2 = p11 + u * p12, p12 + u * p22
        p = hp1 + u * hp2
        innovation = z - prior
        s = p + r
        y2 = innovation * innovation
        if self._scale_max > 1.0:
            self._adapt(innovation, s, p, r, r_nominal)
        if self._fade_alpha > 0.0:
            nu = max(-self._gate_nu, min(self._gate_nu, innovation / math.sqrt(s)))
            self._nu_mean += self._fade_alpha * (nu - self._nu_mean)
            excess = self._nu_mean * self._nu_mean / self._fade_limit
            if excess > 1.0:  # the innovations keep one sign: the level lags, trust it less
                p, p11, p12, p22, hp1, hp2 = (v * excess for v in (p, p11, p12, p22, hp1, hp2))
                s = p + r
        if self._gate2 > 0.0 and y2 > self._gate2 * s:
            self._refused += 1
            if self._refused < self._max_refused:
                self._p, self._p12, self._p22 = p11, p12, p22
                return prior
            self.level, self._p, self._p12, self._p22 = z - b * u, r_nominal * self._scale, 0.0, p22
            self._refused = 0
            return z
        self._refused = 0
        k1, k2 = hp1 / s, hp2 / s
        self.level = level + k1 * innovation
        self._b = b + k2 * innovation
        self._p, self._p12, self._p22 = p11 - k1 * hp1, p12 - k1 * hp2, p22 - k2 * hp2
        return self.level + self._b * u

    def _adapt(self, innovation: float, s: float, p: float, r: float, r_nominal: float) -> None:
        """Covariance matching of the noise scale lambda (class docstring)."""
        y = innovation - self._y_mean  # about the recent mean: a step or a lag is not noise
        self._y_mean += (innovation - self._y_mean) / LAG_WINDOW
        self._scale_mean = matched_noise_scale(self._scale_mean, y, s, p, r, r_nominal, self._alpha,
                                               self._winsor, self._scale_max)
        self._scale = max(self._scale_mean, 1.0)


class SphereArPredictor:
    """The paper's prediction of the virtual robot: sphere projection and AR models (Section 4)."""

    def __init__(self, config: PredictorConfig, initial: VirtualRobot, *, seed: Seed | None = None,
                 gauge: float | None = None) -> None:
        """`seed`: the plan model's seed (a radius table by signed curvature of the plan_regressor's kind),
        else `initial`; `gauge` (m): the belts' B of kappa_b (default: the initial tread)."""
        if initial.tread <= 0.0:
            raise VtrackError(f"initial virtual robot needs a tread > 0 to steer, got {initial.tread!r} m")
        self._config = config
        self._initial = initial
        self._gauge = initial.tread if gauge is None else gauge
        require_positive("predictor", {"gauge": self._gauge})
        knots = BELT_KNOTS if config.plan_regressor == "belts" else KNOTS
        self._plan_model = (PlanModel(initial if seed is None else seed, forgetting=config.plan_forgetting,
                                      prior_std=config.plan_prior_std, knots=knots,
                                      mirror=config.mirror_unseen_direction)
                            if config.plan_model else None)
        self._plan: PlanPoint | None = None
        self._track = SphereTrack()
        self._beta = IntegratedAR(config.order, config.forgetting)
        self._gamma = IntegratedAR(config.order, config.forgetting)
        self._phi = IntegratedAR(config.order, config.forgetting)
        # by model and turning direction (+1 only, unless level_per_direction); empty without level filtering
        self._levels: dict[tuple[IntegratedAR, int], LevelFilter] = {}
        if config.level_noise > 0.0:
            self._levels = {(m, d): LevelFilter(config.level_noise, config.level_drift, config.gate_sigma,
                                                config.gate_max_refused, scale_max=config.noise_scale_max,
                                                window=config.noise_window, restart_std=config.restart_std,
                                                fade_window=config.fade_window,
                                                slope_std=config.level_slope_std)
                            for m in (self._beta, self._gamma, self._phi)
                            for d in ((1, -1) if config.level_per_direction else (1,))}
        self._cos_pole = math.cos(config.pole_margin)
        self._fusing = config.plan_model and config.plan_combine == "fusion"
        self.reset()

    @property
    def config(self) -> PredictorConfig:
        return self._config

    @property
    def measured(self) -> VirtualRobot | None:
        """The last virtual robot measured by paper Eq. 6 (None until |w| first exceeds omega_min)."""
        return self._measured

    @property
    def predicted(self) -> VirtualRobot:
        """The last prediction (the initial robot before any informative motion)."""
        return self._predicted

    @property
    def std(self) -> tuple[float, float, float] | None:
        """Standard deviations (m) of the predicted x_o', y_o', T' from the level filters' (the sphere
        coordinates' spread carried through Eq. 21 and T' = cot(phi) to first order); None without the
        filters or before each coordinate has had a sample. The predictor's quality figure."""
        model = self._plan_model
        if self._fusing:
            return self._fused_std
        level = self._level_std(self._predicted)
        if model is None:
            return level
        level = level or (0.0, 0.0, 0.0)
        sx, sy, st = model.std(self._kappa_ahead)
        return (math.hypot(level[0], sx), math.hypot(level[1], sy),
                math.hypot(level[2], st) if self._config.plan_tread else level[2])

    def _level_std(self, robot: VirtualRobot) -> tuple[float, float, float] | None:
        """The level filters' std of (x_o', y_o', T') at `robot` (None without them or before each
        coordinate has had a sample)."""
        if not self._levels:
            return None
        sg, sb, sp = (self._levels[m, self._direction].std for m in (self._gamma, self._beta, self._phi))
        if not all(math.isfinite(v) for v in (sg, sb, sp)):
            return None
        beta, gamma = self._beta_hat + self._base[0], self._gamma_hat + self._base[1]
        cos_beta = max(abs(math.cos(beta)), 1e-3)
        return (sg * (1.0 + math.tan(gamma) ** 2) / cos_beta, sb * (1.0 + robot.y * robot.y),
                sp * (1.0 + robot.tread * robot.tread))

    @property
    def plan_model(self) -> PlanModel | None:
        """The plan model (None when switched off), for tests and logging."""
        return self._plan_model

    def set_plan(self, plan: PlanPoint | None) -> None:
        """What the desired trajectory asks for this cycle (None: no plan, e.g. not tracking); the next
        `update` learns with plan.now and predicts for plan.ahead."""
        self._plan = plan

    @property
    def sphere(self) -> tuple[float, float]:
        """The latest measured (beta, gamma) on the sphere, rad (beta unwrapped), for logging;
        the initial robot's before any informative motion."""
        if self._track.point is None:
            return self._initial_sphere
        return self._track.beta, self._track.gamma

    def reset(self) -> None:
        """Forget everything: back to the initial robot."""
        self._track.reset()
        for model in (self._beta, self._gamma, self._phi):
            model.reset()
        for level in self._levels.values():
            level.reset()
        if self._plan_model is not None:
            self._plan_model.reset()
        self._plan = None
        self._belts_history: deque[tuple[float, float]] = deque()  # (t, kappa_b) over plan_delay_s
        self._kappa_ahead = 0.0
        self._ahead = (0.0, 0.0, 0.0) if self._plan_model is None else self._plan_model.at(0.0)
        # (beta, gamma, phi) of the plan model's robot this cycle: the AR series are residuals about it
        self._base = (0.0, 0.0, 0.0)
        init = self._initial
        self._measured: VirtualRobot | None = None
        self._predicted = init
        self._paper = init  # fusion: the paper's prediction, fused with the plan model's
        # Start the (beta, gamma, phi) series at the initial robot so a prediction before the first
        # informative sample reconstructs it.
        self._initial_sphere = to_lonlat(_unit((init.x, init.y, 1.0)))
        self._beta_hat, self._gamma_hat = self._initial_sphere
        self._phi_hat = math.atan2(1.0, init.tread)
        self._fused_std: tuple[float, float, float] | None = None
        if self._plan_model is not None and not self._fusing:  # residuals about the model
            self._beta_hat = self._gamma_hat = 0.0
            if self._config.plan_tread:
                self._phi_hat = 0.0
        self._phi_last: float | None = None
        self._sphere_fed = False
        self._direction = 1
        self._u = 0.0

    def update(self, motion: Motion) -> VirtualRobot:
        """Feed one cycle's measured motion; return the virtual robot predicted horizon_steps ahead."""
        cfg = self._config
        v_ox, v_oy, omega, v_l, v_r = motion.v_ox, motion.v_oy, motion.omega, motion.v_l, motion.v_r
        h = homogeneous(v_ox, v_oy, omega, v_r, v_l)  # raises NonFiniteError on bad input
        with contextlib.suppress(UnobservableError):  # hold the last measurement when not turning
            self._measured = virtual_robot(v_ox, v_oy, omega, v_r, v_l, omega_min=cfg.omega_min)
        k = cfg.horizon_steps
        fed = False
        informative = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]) >= cfg.min_information
        turning = abs(omega) >= cfg.omega_min
        ahead = self._learn_plan(motion, h, turning) if self._plan_model is not None else None
        self._u = abs(omega)
        if turning and cfg.level_per_direction and (omega > 0.0) != (self._direction > 0):
            self._turn_direction(1 if omega > 0.0 else -1)
        if informative and (turning or not cfg.hold_while_straight):
            self._feed_sphere(h, k)
            fed = True
        elif self._sphere_fed:
            self._sphere_fed = False  # a pause: the next informative sample starts a new segment
            self._restart(self._beta)
            self._restart(self._gamma)
        if turning:
            phi = self._feed_tread(tread_angle(v_r, v_l, omega) - self._base[2], math.hypot(v_r - v_l, omega))
            self._phi_hat = self._phi.predict(k) if k else phi
            fed = True
        elif self._phi_last is not None:
            self._phi_last = None
            self._restart(self._phi)
        if ahead is not None and (fed or ahead != self._ahead):
            # also while driving straight: the plan knows the coming turn
            self._ahead = ahead
            if self._fusing:
                if fed:
                    self._paper = self._robot_at(self._beta_hat, self._gamma_hat, self._phi_hat)
                self._predicted = self._fuse(self._paper, ahead)
                return self._predicted
            if cfg.plan_combine == "alone":
                self._predicted = self._bounded(*ahead)
                return self._predicted
            base = self._coordinates(ahead)
            self._predicted = self._robot_at(base[0] + self._beta_hat, base[1] + self._gamma_hat,
                                             base[2] + self._phi_hat)
        elif fed:
            self._predicted = self._robot_at(self._beta_hat, self._gamma_hat, self._phi_hat)
        return self._predicted

    def _fuse(self, paper: VirtualRobot, ahead: tuple[float, float, float]) -> VirtualRobot:
        """plan_combine fusion: each of x_o', y_o', T' as the inverse-variance mean of the paper's prediction
        and the plan model's robot ahead (the plan model alone before the level filters have a std); T' the
        paper's alone unless plan_tread."""
        model = self._plan_model
        assert model is not None
        model_std = model.std(self._kappa_ahead)
        level_std = self._level_std(paper)
        if level_std is None:
            self._fused_std = model_std
            return self._bounded(ahead[0], ahead[1], ahead[2] if self._config.plan_tread else paper.tread)
        values, stds = [], []
        fused = (True, True, self._config.plan_tread)
        for a, sa, b, sb, fuse in zip((paper.x, paper.y, paper.tread), level_std, ahead, model_std, fused,
                                      strict=True):
            wa = 1.0 / max(sa * sa, 1e-12)
            wb = 1.0 / max(sb * sb, 1e-12) if fuse else 0.0
            values.append((wa * a + wb * b) / (wa + wb))
            stds.append(math.sqrt(1.0 / (wa + wb)))
        self._fused_std = (stds[0], stds[1], stds[2])
        return self._bounded(*values)

    def _robot_at(self, beta: float, gamma: float, phi: float) -> VirtualRobot:
        """The virtual robot at sphere coordinates (beta, gamma) (Eq. 21) and tread angle phi, bounded."""
        cfg = self._config
        gamma = max(-math.pi / 2, min(math.pi / 2, gamma))
        x, y = reconstruct(beta, gamma, x_bound=cfg.x_bound, y_bound=cfg.y_bound)
        return VirtualRobot(x, y, tread_from_angle(phi, cfg.tread_bounds))

    def _coordinates(self, robot: tuple[float, float, float]) -> tuple[float, float, float]:
        """The residuals' base at a plan model robot: its (beta, gamma, phi), phi 0 without plan_tread."""
        beta, gamma, phi = _coordinates(robot)
        return beta, gamma, phi if self._config.plan_tread else 0.0

    def _bounded(self, x: float, y: float, tread: float) -> VirtualRobot:
        cfg = self._config
        low, high = cfg.tread_bounds
        return VirtualRobot(max(-cfg.x_bound, min(cfg.x_bound, x)), max(-cfg.y_bound, min(cfg.y_bound, y)),
                            max(low, min(high, tread)))

    def _learn_plan(self, motion: Motion, h: tuple[float, float, float],
                    turning: bool) -> tuple[float, float, float]:
        """Feed the plan model with this cycle's motion at the curvature it followed (the plan's, else the
        measured one), set the residuals' base to the model there; return the model's robot for the
        curvature ahead."""
        model = self._plan_model
        assert model is not None
        cfg = self._config
        plan = self._plan
        if cfg.plan_regressor == "belts":
            now = self._belts_followed(motion)
            ahead = now if plan is None else self._belts_ahead(plan)
        elif plan is not None:
            now, ahead = plan.now, plan.ahead
        else:
            now = ahead = motion.omega / motion.v_ox if abs(motion.v_ox) >= MIN_SPEED else 0.0
        if turning:
            omega = motion.omega
            cov = motion.covariance
            if cfg.eq6_covariance and cov is not None:
                c = eq6_covariance(motion.v_ox, motion.v_oy, omega, motion.v_r, motion.v_l, cov,
                                   cfg.belt_noise * cfg.belt_noise)
                variances = (c[0], c[3], c[5])
            else:
                v = (cfg.level_noise or 0.005) ** 2 / (omega * omega)
                variances = (v, v, v)
            model.update(now, omega, h[0], h[1], motion.v_r - motion.v_l, variances)
            if not self._fusing:  # the residuals' base, needed only while feeding
                self._base = self._coordinates(model.at(now))
        self._kappa_ahead = ahead
        return model.at(ahead)

    def _belts_followed(self, motion: Motion) -> float:
        """The measured belts' curvature plan_delay_s before this motion's time: the estimated motion
        follows the belts that late (drive, estimator), as it follows the plan."""
        history = self._belts_history
        history.append((motion.t, belt_curvature(motion.v_r, motion.v_l, self._gauge)))
        cutoff = motion.t - self._config.plan_delay_s
        while len(history) > 1 and history[1][0] <= cutoff:
            history.popleft()
        return history[0][1]

    def _belts_ahead(self, plan: PlanPoint) -> float:
        """The belt curvature the coming command asks for: the controller's feed-forward
        (`commanded_belt_curvature`, the plan's virtual target) with the tread predicted there (fusion: the
        last fused robot's, the fixed point iterating over the cycles; else the predicted or AR model's,
        then one more step with the plan model's T' when it gives T')."""
        model = self._plan_model
        assert model is not None
        cfg = self._config
        tread = self._predicted.tread
        if self._fusing:
            return commanded_belt_curvature(plan, tread, self._gauge)
        if not cfg.plan_tread:
            tread = tread_from_angle(self._phi_hat, cfg.tread_bounds)
        kappa_b = commanded_belt_curvature(plan, tread, self._gauge)
        if cfg.plan_tread:
            tread = tread_from_angle(_coordinates(model.at(kappa_b))[2] + self._phi_hat, cfg.tread_bounds)
            kappa_b = commanded_belt_curvature(plan, tread, self._gauge)
        return kappa_b

    def _feed_sphere(self, h: tuple[float, float, float], k: int) -> None:
        """Feed the sphere models and update the predicted (beta, gamma) (residuals about the plan model's
        when there is one)."""
        beta, gamma = self._track.update(h)
        beta, gamma = beta - self._base[0], gamma - self._base[1]
        information = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
        self._sphere_fed = True
        gamma = self._feed(self._gamma, gamma, information)
        self._gamma_hat = self._gamma.predict(k) if k else gamma
        point = self._track.point
        if point is not None and abs(point[0]) < self._cos_pole:
            beta = self._feed(self._beta, beta, information)
            self._beta_hat = self._beta.predict(k) if k else beta
        elif self._beta.last is not None:
            self._restart(self._beta)  # longitude is meaningless at the chart's pole: hold it

    def _feed_tread(self, phi: float, information: float) -> float:
        """Unwrap phi modulo pi against the previous sample, feed it and return the level fed."""
        previous = self._phi_last
        if previous is None:
            previous = self._phi_hat
        phi = previous + ((phi - previous + math.pi / 2) % math.pi - math.pi / 2)
        self._phi_last = phi
        return self._feed(self._phi, phi, information)

    def _feed(self, model: IntegratedAR, z: float, information: float) -> float:
        """Feed sample z to a coordinate's AR model, through its level filter when there is one (at this
        cycle's |w|, for a level linear in it); return the level fed."""
        level = self._levels.get((model, self._direction))
        if level is not None:
            z = level.update(z, information, self._u)
        model.update(z)
        return z

    def _restart(self, model: IntegratedAR) -> None:
        model.restart()
        level = self._levels.get((model, self._direction))
        if level is not None:
            level.restart()

    def _turn_direction(self, direction: int) -> None:
        """The turn reversed (level_per_direction): every series restarts, from that direction's levels."""
        self._direction = direction
        for model in (self._beta, self._gamma, self._phi):
            self._restart(model)


def _coordinates(robot: tuple[float, float, float]) -> tuple[float, float, float]:
    """(beta, gamma, phi) of a virtual robot (x_o', y_o', T'): its point on the sphere (Eq. 19,
    `to_lonlat` of (x, y, 1) / |(x, y, 1)| written out) and its tread angle."""
    x, y, tread = robot
    return math.atan(y), math.asin(x / math.sqrt(x * x + y * y + 1.0)), math.atan2(1.0, tread)


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)
