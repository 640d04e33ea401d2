"""Compute time of one control cycle: estimation + prediction + control, with a baseline in the same run.

A synthetic crawler follows a figure-eight exactly, slipping like a fixed virtual robot
(x_o' 0.03 m, T' 0.40 m), and its sensors report at the contract rates with the simulator's noise:
per 10 ms cycle 1 TrackSpeeds, 2 ImuGyro, 2 ImuAccel, 0.5 OdomVelocity, 0.2 OdomPose (40 ms late).
Each cycle is timed in three parts: the estimator (sample calls + estimate), the sphere-AR predictor
(with the plan it is given and the estimator's velocity covariance, as the vehicle-service loop gives
them) and the virtual-robot controller. The baseline is a bare filterpy KalmanFilter predict + update
(6 states, 3 measurements: `vtrack bench --perf`'s), the smallest thing a filterpy-based cycle could cost.
`--sleep-ms 10` sleeps that long before each cycle and before each baseline call, as the service's
loop does between its cycles: on a shared machine the caches are then cold for both.

    .venv/bin/python tools/bench_cycle.py [--cycles 3000]
    .venv/bin/python tools/bench_cycle.py --cycles 1000 --sleep-ms 10    # at the service's cadence

Targets (issue 3): total median <= 200 us, p99 <= 500 us on one core.
"""

from __future__ import annotations

import argparse
import gc
import math
import time

import numpy as np

from harness.benchperf import kalman_baseline_filter
from vtrack.controllers import VirtualRobotController
from vtrack.estimation import StateEstimator
from vtrack.kinematics import Motion, VirtualRobot
from vtrack.paths import figure_eight
from vtrack.prediction import PredictorConfig, SphereArPredictor
from vtrack.strategies import PredictedParameters

PERIOD = 0.01
X_O, TREAD, POSE_LATENCY = 0.03, 0.40, 0.04


def _samples(trajectory, cycle: int, rng: np.random.Generator):
    """The sensor calls due in cycle `cycle` (times in (t - PERIOD, t]) as (method name, args)."""
    calls = []
    for k in (1, 2):  # 200 Hz IMU
        t = cycle * PERIOD + k * 0.005
        p = trajectory.sample(t)
        calls.append(("gyro", (t, 0.0, 0.0, p.omega + 0.002 + rng.normal(0.0, 0.0037))))
        calls.append(("accel", (t, rng.normal(0.0, 0.032), p.v * p.omega + rng.normal(0.0, 0.032), 9.81)))
    t = (cycle + 1) * PERIOD
    p = trajectory.sample(t)
    calls.append(("belts", (t, p.v - p.omega * TREAD / 2, p.v + p.omega * TREAD / 2)))
    if cycle % 2 == 0:
        calls.append(("ground_velocity", (t, p.v + rng.normal(0.0, 0.005), -X_O * p.omega, 100.0)))
    if cycle % 5 == 0:
        q = trajectory.sample(max(0.0, t - POSE_LATENCY))
        calls.append(("pose", (t - POSE_LATENCY, q.x + rng.normal(0.0, 0.005), q.y, q.theta)))
    return calls


def _stats(values_us: np.ndarray) -> str:
    return f"median {np.median(values_us):7.1f} us   p99 {np.percentile(values_us, 99):7.1f} us"


def run(cycles: int, sleep_s: float = 0.0) -> dict[str, np.ndarray]:
    trajectory = figure_eight(2.0, 0.3)
    estimator = StateEstimator()
    source = PredictedParameters(SphereArPredictor(PredictorConfig(), VirtualRobot(0.0, 0.0, 0.25)))
    controller = VirtualRobotController()
    rng = np.random.default_rng(1)
    feeds = [_samples(trajectory, c % int(trajectory.duration / PERIOD), rng) for c in range(cycles)]
    clock = time.perf_counter
    parts = {name: np.zeros(cycles) for name in ("estimation", "prediction", "control")}
    robot = VirtualRobot(0.0, 0.0, 0.25)
    for c, calls in enumerate(feeds):
        now = (c + 1) * PERIOD
        if sleep_s:
            time.sleep(sleep_s)
        t0 = clock()
        for method, args in calls:
            getattr(estimator, method)(*args)
        estimate = estimator.estimate(now)
        t1 = clock()
        if estimate.status.converged:
            planned = source.predictor.config.plan_model  # as the loop: the plan only for the plan model
            if planned:
                source.set_plan(trajectory, math.fmod(now, trajectory.duration))
            robot = source.update(Motion(now, estimate.v_ox, estimate.v_oy, estimate.omega,
                                         estimate.v_l, estimate.v_r,
                                         estimate.velocity_covariance() if planned else None))
        t2 = clock()
        controller.command(trajectory, math.fmod(now, trajectory.duration), estimate.pose, robot)
        t3 = clock()
        parts["estimation"][c], parts["prediction"][c], parts["control"][c] = t1 - t0, t2 - t1, t3 - t2
    return {name: 1e6 * values[100:] for name, values in parts.items()}  # skip the start-up


def baseline(cycles: int, sleep_s: float = 0.0) -> np.ndarray:
    kf, z = kalman_baseline_filter()
    out = np.zeros(cycles)
    for c in range(cycles):
        if sleep_s:
            time.sleep(sleep_s)
        t0 = time.perf_counter()
        kf.predict()
        kf.update(z)
        out[c] = time.perf_counter() - t0
    return 1e6 * out[100:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000, help="control cycles to time (default 3000)")
    parser.add_argument("--sleep-ms", type=float, default=0.0,
                        help="sleep before each cycle and each baseline call (default 0: back to back)")
    args = parser.parse_args()
    sleep_s = 1e-3 * args.sleep_ms
    gc.collect()
    parts = run(args.cycles, sleep_s)
    total = parts["estimation"] + parts["prediction"] + parts["control"]
    base = baseline(args.cycles, sleep_s)
    cadence = f"{args.sleep_ms:g} ms sleep before each" if sleep_s else "back to back"
    print(f"control cycle, {args.cycles} cycles, {cadence} (synthetic figure-eight, contract sensor rates)")
    for name, values in parts.items():
        print(f"  {name:<11} {_stats(values)}")
    print(f"  {'total':<11} {_stats(total)}   (target: median <= 200 us, p99 <= 500 us)")
    print(f"  {'baseline':<11} {_stats(base)}   (bare filterpy KalmanFilter predict + update, {cadence})")
    print(f"  total / baseline, medians: {np.median(total) / np.median(base):.1f}x")


if __name__ == "__main__":
    main()
