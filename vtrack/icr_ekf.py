"""The virtual robot tracked by an EKF over the tracks' instantaneous centres of rotation.

After Pentzer, Brennan and Reichard, "Model-based prediction of skid-steer robot kinematics using
online estimation of track instantaneous centers of rotation", J. Field Robotics 31(3), 2014: the
state is (y_ICRl, y_ICRr, x_ICRv), modelled as random walks, and the measurement is the body
motion those centres imply for the measured belt speeds. In this project's convention (NOTES.md,
paper Eq. 6: y_l* = (v_ox - v_l)/w, y_r* = (v_ox - v_r)/w, x_o' = -v_oy/w):

    w    = (v_r - v_l) / (y_l - y_r)
    v_ox = (v_r y_l - v_l y_r) / (y_l - y_r)      (= v_r + w y_r = v_l + w y_l)
    v_oy = -x_v w

and the virtual robot is x = x_v, y = (y_l + y_r)/2, T' = y_l - y_r. It is the best-known
alternative to the paper's sphere-AR prediction and the benchmark's "ekf-icr" controller.

While |w| < omega_min the measurement's Jacobian vanishes with the belt difference and straight-line
longitudinal slip would drag the centres towards infinity, so the filter only predicts (holds the
estimate, covariance growing). Innovations beyond a chi-square gate are rejected and counted.
The estimate is clipped to the configured bounds after each update; a non-finite step resets it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from vtrack.errors import NonFiniteError, VtrackError, require_positive
from vtrack.kinematics import Motion, VirtualRobot


@dataclass(frozen=True, slots=True)
class IcrEkfConfig:
    """Noise and bounds of IcrEkf (SI units).

    process_std: random-walk intensity of each centre (m/sqrt(s)), i.e. how fast the ground may
    move them; measurement_std: noise of the measured (v_ox, v_oy, omega) (m/s, m/s, rad/s).
    """

    process_std: float = 0.05
    measurement_std: tuple[float, float, float] = (0.01, 0.01, 0.01)
    initial_std: float = 0.1
    omega_min: float = 0.05
    gate_probability: float = 0.9999
    x_bound: float = 0.5
    y_bound: float = 0.5
    tread_bounds: tuple[float, float] = (0.15, 1.5)
    max_dt: float = 0.5  # longest time step credited to the random walk (s)

    def __post_init__(self) -> None:
        require_positive("ICR EKF", {name: getattr(self, name) for name in (
            "process_std", "initial_std", "omega_min", "x_bound", "y_bound", "max_dt")})
        stds = self.measurement_std
        if len(stds) != 3 or not all(math.isfinite(s) and s > 0.0 for s in stds):
            raise VtrackError(f"ICR EKF measurement_std must be three finite numbers > 0, got {stds!r}")
        if not (0.0 < self.gate_probability < 1.0):
            raise VtrackError(f"ICR EKF gate_probability must lie in (0, 1), got {self.gate_probability!r}")
        low, high = self.tread_bounds
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low < high):
            raise VtrackError(f"ICR EKF tread_bounds must satisfy 0 < min < max, got {self.tread_bounds!r}")


def icr_motion(state: np.ndarray, v_r: float, v_l: float) -> np.ndarray:
    """Body motion (v_ox, v_oy, omega) implied by the centres (y_l, y_r, x_v) and the belts (Pentzer)."""
    y_l, y_r, x_v = state
    d = y_l - y_r
    omega = (v_r - v_l) / d
    return np.array([(v_r * y_l - v_l * y_r) / d, -x_v * omega, omega])


def icr_jacobian(state: np.ndarray, v_r: float, v_l: float) -> np.ndarray:
    """d(v_ox, v_oy, omega) / d(y_l, y_r, x_v) of `icr_motion`."""
    y_l, y_r, x_v = state
    d = y_l - y_r
    k = (v_r - v_l) / (d * d)
    return np.array([
        [-y_r * k, y_l * k, 0.0],
        [x_v * k, -x_v * k, -(v_r - v_l) / d],
        [-k, k, 0.0],
    ])


class IcrEkf:
    """Online estimate of the virtual robot from the track ICRs (Pentzer et al. 2014), on filterpy's EKF."""

    def __init__(self, initial: VirtualRobot, config: IcrEkfConfig | None = None) -> None:
        self._config = config or IcrEkfConfig()
        self._initial = initial
        self._gate = float(chi2.ppf(self._config.gate_probability, 3))
        self._R = np.diag(np.square(self._config.measurement_std))
        self._ekf = ExtendedKalmanFilter(dim_x=3, dim_z=3)
        self.rejected = 0
        self.reset()

    @property
    def config(self) -> IcrEkfConfig:
        return self._config

    @property
    def robot(self) -> VirtualRobot:
        """The current estimate as a virtual robot."""
        y_l, y_r, x_v = (float(v) for v in self._ekf.x)
        return VirtualRobot(x_v, 0.5 * (y_l + y_r), y_l - y_r)

    @property
    def state(self) -> tuple[float, float, float]:
        """(y_ICRl, y_ICRr, x_ICRv), m."""
        y_l, y_r, x_v = (float(v) for v in self._ekf.x)
        return y_l, y_r, x_v

    @property
    def covariance(self) -> np.ndarray:
        return self._ekf.P.copy()

    def reset(self) -> None:
        """Back to the initial robot with the initial uncertainty."""
        init = self._initial
        self._ekf.x = np.array([init.y + 0.5 * init.tread, init.y - 0.5 * init.tread, init.x])
        self._ekf.P = np.eye(3) * self._config.initial_std**2
        self._ekf.F = np.eye(3)
        self._t: float | None = None
        self.rejected = 0

    def update(self, motion: Motion) -> VirtualRobot:
        """Predict (random walk over the time since the last call) and, while turning, correct."""
        cfg, ekf = self._config, self._ekf
        values = (motion.t, motion.v_ox, motion.v_oy, motion.omega, motion.v_l, motion.v_r)
        if not all(math.isfinite(v) for v in values):
            raise NonFiniteError(f"ICR EKF needs a finite motion, got {motion!r}")
        dt = 0.0 if self._t is None else min(cfg.max_dt, max(0.0, motion.t - self._t))
        self._t = motion.t
        if dt > 0.0:
            ekf.Q = np.eye(3) * (cfg.process_std**2 * dt)
            ekf.predict()
        if abs(motion.omega) >= cfg.omega_min:
            self._correct(motion)
        return self.robot

    def _correct(self, motion: Motion) -> None:
        ekf, v_r, v_l = self._ekf, motion.v_r, motion.v_l
        z = np.array([motion.v_ox, motion.v_oy, motion.omega])
        H = icr_jacobian(ekf.x, v_r, v_l)
        innovation = z - icr_motion(ekf.x, v_r, v_l)
        S = H @ ekf.P @ H.T + self._R
        if float(innovation @ np.linalg.solve(S, innovation)) > self._gate:
            self.rejected += 1
            return
        ekf.update(z, icr_jacobian, icr_motion, R=self._R, args=(v_r, v_l), hx_args=(v_r, v_l))
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))):
            self.reset()
            return
        self._clip()

    def _clip(self) -> None:
        """Keep the centres inside the configured bounds (T' > 0 so the estimate stays a robot)."""
        cfg = self._config
        y_l, y_r, x_v = self._ekf.x
        centre = min(cfg.y_bound, max(-cfg.y_bound, 0.5 * (y_l + y_r)))
        tread = min(cfg.tread_bounds[1], max(cfg.tread_bounds[0], y_l - y_r))
        x_v = min(cfg.x_bound, max(-cfg.x_bound, x_v))
        self._ekf.x = np.array([centre + 0.5 * tread, centre - 0.5 * tread, x_v])
