"""Shared by the sim tests: drive the simulator in lockstep with MotorCommand frames, as a bridge would."""

from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest

from firmware_protocol.codec import Sequencer, encode_frame
from firmware_protocol.messages import Mode, MotorCommand
from recording.truth import TRUTH_SCALARS, TruthColumns, TruthSample
from sim.simulator import SimConfig, Simulator


class Driver:
    """Sends one valid MotorCommand per 10 ms control cycle and collects the simulator's frames."""

    def __init__(self, sim: Simulator, period: float = 0.01) -> None:
        self.sim = sim
        self.period = period
        self.seq = Sequencer()
        self.frames: list[can.Message] = []

    def command(self, left: float, right: float, mode: Mode = Mode.DRIVE) -> None:
        msg = MotorCommand(left, right, mode)
        self.sim.receive(encode_frame(msg, self.seq.next(MotorCommand), self.sim.t))

    def drive(self, left: float, right: float, duration: float, mode: Mode = Mode.DRIVE,
              *, keep: bool = False) -> list[TruthSample]:
        """Command (left, right) every cycle for `duration` s; the truth after each cycle."""
        truths = []
        for _ in range(round(duration / self.period)):
            self.command(left, right, mode)
            frames = self.sim.run_until(self.sim.t + self.period)
            if keep:
                self.frames.extend(frames)
            truths.append(self.sim.truth())
        return truths

    def idle(self, duration: float) -> list[TruthSample]:
        """Send nothing for `duration` s (truth every cycle)."""
        truths = []
        for _ in range(round(duration / self.period)):
            self.sim.run_until(self.sim.t + self.period)
            truths.append(self.sim.truth())
        return truths


def make_sim(**overrides: object) -> Simulator:
    """A simulator with exact sensors unless `noise` is given."""
    from sim.sensors import SensorNoise

    overrides.setdefault("noise", SensorNoise.exact())
    return Simulator(dataclasses.replace(SimConfig(), **overrides))


def test_driver_commands_are_accepted_and_move_the_crawler() -> None:
    driver = Driver(make_sim())
    truths = driver.drive(0.3, 0.3, 1.0)
    assert driver.sim.rejected_commands == 0
    assert truths[-1].x > 0.2


def test_truth_columns_log_every_sample_and_the_ground_where_it_changes() -> None:
    grounds = ["concrete", "concrete", "dry_sand", "dry_sand", "concrete"]
    samples = [TruthSample(0.01 * k, 0.1 * k, 0.0, 0.0, 0.3, 0.0, 0.0, 0.3, 0.3, 0.0, 0.0, 0.25, ground)
               for k, ground in enumerate(grounds)]
    to_columns = TruthColumns()
    first = {entity: rows for entity, rows, _ in to_columns(samples[:2])}
    assert set(first) == {"world/path/truth", "truth/ground", *TRUTH_SCALARS}
    assert list(first["truth/ground"]) == [0]  # the first sample of a recording names its ground
    rest = {entity: rows for entity, rows, _ in to_columns(samples[2:])}
    assert all(list(rest[e]) == [0, 1, 2] for e in TRUTH_SCALARS)
    assert list(rest["truth/ground"]) == [0, 2]  # a batch's first sample continues the ground before


def test_truth_theta_is_unwrapped_across_batches_and_the_path_continues() -> None:
    """theta crosses +-pi at every sample's quarter turn; logged in two batches it has no jump."""
    theta = [math.atan2(math.sin(a), math.cos(a)) for a in np.arange(0.0, 8.0, 0.5)]
    samples = [TruthSample(0.01 * k, 0.1 * k, 0.2, th, 0.3, 0.0, 0.0, 0.3, 0.3, math.nan, math.nan, math.nan,
                           "concrete")
               for k, th in enumerate(theta)]
    to_columns = TruthColumns()
    values, first_points = [], []
    for batch in (samples[:7], samples[7:]):
        columns = {entity: column for entity, _, column in to_columns(batch)}
        values += next(iter(columns["truth/theta"])).as_arrow_array().to_pylist()
        strips = next(iter(columns["world/path/truth"])).as_arrow_array().to_pylist()
        first_points.append(strips[0][0][0])  # the batch's first segment starts at...
    assert [v[0] for v in values] == pytest.approx(np.arange(0.0, 8.0, 0.5))
    assert first_points[0][:2] == pytest.approx([0.0, 0.2])  # ...the first sample itself, at the start
    assert first_points[1][:2] == pytest.approx([0.6, 0.2])  # ...the batch before's last sample
