"""The virtual robot as a function of what the desired trajectory asks for: a plan model learnt online.

The parameters of the virtual robot depend mostly on the turn being driven (its curvature and
direction) and the ground (docs/sim.md "Slip trends"; Focchi et al. 2024 fit the slips against the
turning radius; `vtrack calibrate` measures them by radius). The controller knows the curvature of the
coming cycles from the desired trajectory (paper Eqs. 8-10), so a model p(kappa) tells it the
parameters of the turn it is about to drive, where a series model in time only lags the change.

The model: per turning direction, x_o', y_o' and T' piecewise linear in |kappa| over fixed knots
(`KNOTS` of the path's curvature, or `BELT_KNOTS` of the belts', the calibration's radius-table
coordinate: a radius table learnt online). It is fitted on paper Eq. 6 in its linear form,
h = omega (x_o', y_o', 1) and v_r - v_l = T' omega (Eq. 19's numerators), so the regressor omega phi(kappa)
is shared by the three outputs and the fit is one weighted recursive least squares with a forgetting
factor and one covariance. Unbiased as Seegmiller, Rogers-Marcovitz and Kelly's online identification of
slip models keeps it (IPEM): the regressor is what is commanded (the plan's curvature, noise free; the
belts', from the encoders, nearly so), not a noisy measurement (errors in variables bias a least-squares
fit towards zero), and the noisy velocities enter only as the outputs, never divided by the noisy omega
(the ratio of Eq. 6 is biased where omega is small; its linear form is not, and weighs each sample by
its information omega^2 / r).

Forgetting with a bounded covariance: a knot that is not excited keeps its variance at most the prior's
(plain exponential forgetting would wind it up without bound). A ground the fit has not learnt shows in
its innovations, and reopens its covariance (CHI2_REOPEN) so it relearns at once.

Plain Python floats: n is 7 or 8, and this runs once per control cycle.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

from vtrack.errors import NonFiniteError, VtrackError
from vtrack.kinematics import VirtualRobot
from vtrack.trajectory import Trajectory
from vtrack.virtual_trajectory import DEFAULT_DT_ALPHA, MAX_SIN_ALPHA, target_values

KNOTS: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
"""|path curvature| knots of the model (1/m): straight to the 0.2 m radius the trajectory generators allow."""
BELT_KNOTS: tuple[float, ...] = (0.0, 1.0, 2.0, 3.5, 5.0, 7.0, 10.0, 15.0)
"""|belt curvature| knots (1/m): the 0.2 m radius at a tread of up to 3 gauges (kappa_b = kappa T' / B)."""
Seed = VirtualRobot | Callable[[float], VirtualRobot]
"""A plan model's seed: one robot for every curvature, or the robot at a signed curvature (a radius table)."""
CHI2_ALPHA = (0.01, 0.1)
"""Weights of a sample in the two running means of each output's normalised squared innovation: the long
one (~100 samples) scales the std (how well the noise model explains the measurements), the recent one
(~10, the level filters' LAG_WINDOW) tells a ground the model has not learnt within 0.1 s at 100 Hz."""
CHI2_REOPEN = 9.0
"""The recent mean, in units of the long one (3 sigma, persistently), above which the fit is taken to
describe another ground: its covariance reopens to the prior (the knots' values kept), so it relearns as
fast as it first learnt, and its std says so meanwhile (covariance resetting in RLS)."""
MIN_SPEED = 0.02
"""Desired speed (m/s) below which the plan asks for no curvature (the start and end ramps' v_min)."""


@dataclass(frozen=True, slots=True)
class PlanPoint:
    """What the desired trajectory asks for: the curvature the measured motion followed (`now`, the
    plan at this cycle's time less the delay of the vehicle's response), the curvature and speed of the
    coming cycles (`ahead`, `speed_ahead`) the controller's parameters are for, and there the virtual
    target's speeds (`virtual`: Eq. 14's V_o'd and omega_o'd for the robot the controller steers; None:
    not worked out)."""

    now: float
    ahead: float
    speed_ahead: float
    virtual: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        values = (self.now, self.ahead, self.speed_ahead, *(self.virtual or ()))
        if not all(math.isfinite(v) for v in values):
            raise NonFiniteError(f"plan point must be finite, got {self!r}")


def curvature_of(sample: tuple[float, ...]) -> float:
    """Curvature omega / v (1/m) of a trajectory sample (t, x, y, theta, v, omega); 0 while v is small."""
    v = sample[4]
    return sample[5] / v if abs(v) >= MIN_SPEED else 0.0


def plan_point(trajectory: Trajectory, t: float, lead_s: float, delay_s: float,
               centre: tuple[float, float] | None = None, drift: float = 0.0) -> PlanPoint:
    """The plan at trajectory time t: the curvature delay_s before (what this cycle's measured motion
    followed) and the curvature and speed lead_s after (what the coming commands are for); with the
    virtual `centre` (x_o', y_o', m) and lateral `drift` (m/s) the controller steers with, also the
    virtual target it will steer to then, as it works it out (`target_values`, Eq. 11 clipped as in the
    loop)."""
    now = curvature_of(trajectory.sample_tuple(t - delay_s))
    if centre is None:
        ahead = trajectory.sample_tuple(t + lead_s)
        return PlanPoint(now, curvature_of(ahead), ahead[4])
    target, ahead, _ = target_values(trajectory, t + lead_s, centre[0], centre[1], DEFAULT_DT_ALPHA,
                                     MAX_SIN_ALPHA, drift)
    return PlanPoint(now, curvature_of(ahead), ahead[4], (target[3], target[4]))


def belt_curvature(v_r: float, v_l: float, gauge: float) -> float:
    """kappa_b = 2 (v_r - v_l) / (B (v_r + v_l)) (1/m): the curvature the belts would drive without slip,
    the calibration's radius-table coordinate; 0 with equal belts (straight, or at standstill), +-inf for a
    spin on the spot, signed as the turn (the model and the radius table hold their last knot beyond)."""
    dv, total = v_r - v_l, v_r + v_l
    if dv == 0.0:
        return 0.0
    if total == 0.0:
        return math.copysign(math.inf, dv)
    return 2.0 * dv / (gauge * total)


def commanded_belt_curvature(plan: PlanPoint, tread: float, gauge: float) -> float:
    """The belt curvature kappa_b the controller's feed-forward commands for the plan ahead with a virtual
    robot of this tread: Eq. 18's belts V_o'd -+ omega_o'd T' / 2 of the virtual target, kappa_b =
    omega_o'd T' / (B V_o'd) (without `plan.virtual`, V and omega of the plan: kappa T' / B). The virtual
    centre's offset and d(alpha)/dt move it from kappa T' / B: a longitudinal slip (y_o' < 0) and a turn
    that unwinds command less, one that winds up more (on the figure-eight, 10-15 % of kappa_b). +-inf
    where V_o'd <= 0 (the virtual centre at or beyond the turn's centre: the belts counter-rotate). 0 on a
    straight (kappa 0), the model's straight knot, whatever a clothoid's start asks of d(alpha)/dt there:
    with the centre of a run's first seconds that term sent the model to the other direction's knots
    (hard suite, h05 seed 2: 4.2 cm RMS against 1.3)."""
    if plan.ahead == 0.0:
        return 0.0
    if plan.virtual is None:
        return plan.ahead * tread / gauge
    v, omega = plan.virtual
    if v <= 0.0:
        return math.copysign(math.inf, omega)
    return omega * tread / (gauge * v)


def _hat(knots: tuple[float, ...], kappa: float) -> tuple[int, float]:
    """(i, f): |kappa| lies between knots i and i + 1 at fraction f (held beyond the last)."""
    k = abs(kappa)
    if k >= knots[-1]:
        return len(knots) - 2, 1.0
    i = bisect.bisect_right(knots, k) - 1
    return i, (k - knots[i]) / (knots[i + 1] - knots[i])


class _DirectionFit:
    """One turning direction's fit: theta[j] = (x_o', y_o', T') at knot j, covariance P over the knots."""

    def __init__(self, robots: list[VirtualRobot], prior_variance: float) -> None:
        n = len(robots)
        self.theta = [[r.x, r.y, r.tread] for r in robots]
        self.P = [[prior_variance if i == j else 0.0 for j in range(n)] for i in range(n)]
        self.p0 = prior_variance

    def at(self, i: int, f: float) -> tuple[float, float, float]:
        a, b = self.theta[i], self.theta[i + 1]
        g = 1.0 - f
        return (g * a[0] + f * b[0], g * a[1] + f * b[1], g * a[2] + f * b[2])

    def reopen(self) -> None:
        """Back to the prior's covariance, keeping the knots' values (covariance resetting in RLS)."""
        n = len(self.theta)
        self.P = [[self.p0 if i == j else 0.0 for j in range(n)] for i in range(n)]

    def variance(self, i: int, f: float) -> float:
        """phi^T P phi at (i, f): the variance of the model's value there, in units of the noise's."""
        g, P = 1.0 - f, self.P
        return g * g * P[i][i] + 2.0 * g * f * P[i][i + 1] + f * f * P[i + 1][i + 1]

    def update(self, i: int, f: float, omega: float, outputs: tuple[float, float, float], r: float,
               forgetting: float) -> tuple[float, float, float]:
        """One weighted RLS step with regressor omega phi (nonzero at knots i, i + 1); returns the
        squared innovations of x_o', y_o', T' in units of the noise r (for the noise estimate)."""
        # Explicit loops over the upper triangle: for n = 7 they beat numpy's per-call overhead.
        P, theta, n = self.P, self.theta, len(self.theta)
        a_i, a_j = omega * (1.0 - f), omega * f
        j = i + 1
        Pa = [row[i] * a_i + row[j] * a_j for row in P]
        s = r + a_i * Pa[i] + a_j * Pa[j]
        if not (s > 0.0 and math.isfinite(s)):
            return (0.0, 0.0, 0.0)
        ti, tj = theta[i], theta[j]
        e0 = (outputs[0] - (a_i * ti[0] + a_j * tj[0])) / s
        e1 = (outputs[1] - (a_i * ti[1] + a_j * tj[1])) / s
        e2 = (outputs[2] - (a_i * ti[2] + a_j * tj[2])) / s
        inv_lam = 1.0 / forgetting
        p0 = self.p0
        for k in range(n):
            g = Pa[k]
            row = theta[k]
            row[0] += g * e0
            row[1] += g * e1
            row[2] += g * e2
            Pk = P[k]
            g /= s
            for m in range(k, n):
                Pk[m] = P[m][k] = (Pk[m] - g * Pa[m]) * inv_lam
        for k in range(n):  # bounded forgetting: no knot less certain than the prior (D P D, D <= 1)
            if P[k][k] > p0:
                d = math.sqrt(p0 / P[k][k])
                for m in range(n):
                    P[k][m] *= d
                    P[m][k] *= d
        return (e0 * e0 * s, e1 * e1 * s, e2 * e2 * s)


class PlanModel:
    """x_o', y_o', T' as functions of the signed curvature asked for, fitted online (module doc).

    `initial(kappa)` seeds the knots (the calibrated profile's radius table, or a constant robot);
    `prior_std` (m) is the seed's standard deviation at each knot; `forgetting` in (0, 1] weighs a sample
    n cycles old by forgetting**n. Samples are fed with their noise variance r of h's components (m/s)^2.
    `knots`: the |curvature| knots, of the path (KNOTS) or of the belts (BELT_KNOTS). `mirror`: with a
    constant seed, a turning direction not fed yet reads the other direction's knots, y_o' mirrored (a
    symmetric crawler), until its first sample; a radius table's own values are kept.
    """

    def __init__(self, initial: Seed, *, forgetting: float, prior_std: float,
                 knots: tuple[float, ...] = KNOTS, mirror: bool = False) -> None:
        if not (0.0 < forgetting <= 1.0):
            raise VtrackError(f"plan model forgetting must lie in (0, 1], got {forgetting!r}")
        if not (math.isfinite(prior_std) and prior_std > 0.0):
            raise VtrackError(f"plan model prior_std must be finite and > 0, got {prior_std!r}")
        self._seed = initial
        self._knots = knots
        self._forgetting = forgetting
        self._p0 = prior_std * prior_std
        self._mirror = mirror and isinstance(initial, VirtualRobot)
        self.reset()

    def reset(self) -> None:
        seed = self._seed
        def robots(d: int) -> list[VirtualRobot]:
            return [seed if isinstance(seed, VirtualRobot) else seed(d * k) for k in self._knots]

        self._fits = {d: _DirectionFit(robots(d), self._p0) for d in (1, -1)}
        self._fed: set[int] = set()  # the directions fed a sample since the reset
        self._scale = [1.0, 1.0, 1.0]  # variance of y_o', T' noise relative to x_o''s (learnt)
        # long and recent mean normalised squared innovation of each output (CHI2_ALPHA): whether the noise
        # model, and the model's form, explain the measurements (> 1: they do not, the std grows)
        self._chi2 = [1.0, 1.0, 1.0]
        self._recent = [1.0, 1.0, 1.0]

    def _mirrored(self, d: int) -> bool:
        """Whether direction d reads the other's knots: not fed yet, the other has been (`mirror`)."""
        return self._mirror and d not in self._fed and -d in self._fed

    def at(self, kappa: float) -> tuple[float, float, float]:
        """The modelled virtual robot (x_o', y_o', T') at curvature kappa (1/m, counter-clockwise +)."""
        d = 1 if kappa >= 0.0 else -1
        if self._mirrored(d):
            x, y, tread = self._fits[-d].at(*_hat(self._knots, kappa))
            return x, -y, tread
        return self._fits[d].at(*_hat(self._knots, kappa))

    def std(self, kappa: float) -> tuple[float, float, float]:
        """Standard deviations (m) of the modelled x_o', y_o', T' at kappa (the fit's covariance, scaled
        by how well the noise model explains the innovations; a direction not fed yet: the prior's)."""
        v = self._fits[1 if kappa >= 0.0 else -1].variance(*_hat(self._knots, kappa))
        sx, sy, st = (math.sqrt(v * s * max(c, 1.0)) for s, c in zip(self._scale, self._chi2, strict=True))
        return sx, sy, st

    def update(self, kappa: float, omega: float, h_x: float, h_y: float, dv: float,
               variances: tuple[float, float, float]) -> None:
        """Feed one turning sample: the plan's curvature, the measured omega, h = (x_o' w, y_o' w, w)'s
        first two components, dv = v_r - v_l, and the variances of x_o', y_o', T' from Eq. 6's
        covariance (`eq6_covariance`); the fit's weight is omega^2 / var(h_x) = 1 / var(x_o')."""
        var_x = variances[0]
        if not (var_x > 0.0 and math.isfinite(var_x)):
            return
        r = omega * omega * var_x
        d = 1 if kappa >= 0.0 else -1
        fit = self._fits[d]
        if self._mirrored(d):  # its first sample: from the other's knots, mirrored, a fit of its own
            fit.theta = [[x, -y, tread] for x, y, tread in self._fits[-d].theta]
        self._fed.add(d)
        chi2 = fit.update(*_hat(self._knots, kappa), omega, (h_x, h_y, dv), r, self._forgetting)
        for m in (1, 2):
            self._scale[m] += 0.01 * (variances[m] / var_x - self._scale[m])
        slow, fast = CHI2_ALPHA
        reopen = False
        for m in range(3):
            z = chi2[m] / self._scale[m]
            relative = min(z / max(self._chi2[m], 1.0), 25.0)  # against the long mean: the noise's own level
            self._chi2[m] += slow * (min(z, 25.0) - self._chi2[m])
            self._recent[m] += fast * (relative - self._recent[m])
            reopen = reopen or self._recent[m] > CHI2_REOPEN
        if reopen:
            fit.reopen()
            self._recent = [1.0, 1.0, 1.0]

