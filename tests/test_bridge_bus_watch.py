"""Who is on the bus: a second sender of crawler messages (two simulators), no crawler at all, and a
single sender that loses frames (no false alarm). Real simulators' frames into the real loop."""

from __future__ import annotations

import logging
import random

import pytest

from bridge.bus_watch import ALTERNATIONS, SenderWatch
from bridge.config import default_config
from bridge.loop import NO_CRAWLER_S, ControlLoop
from sim.faults import Corrupt
from sim.simulator import SimConfig, Simulator
from station.commands import format_status

PERIOD = default_config().period_s


def _run(loop: ControlLoop, sims: list[Simulator], seconds: float, start: int = 1) -> int:
    k = start
    for k in range(start, start + round(seconds / PERIOD)):
        now = k * PERIOD
        frames = sorted((f for sim in sims for f in sim.run_until(now)), key=lambda f: f.timestamp)
        loop.read([(f.timestamp, f) for f in frames])
        loop.update(now)
        for frame in loop.write(now):
            for sim in sims:
                sim.receive(frame)
    return k + 1


def test_two_simulators_on_one_bus_are_reported_once_and_listed_in_status(
        caplog: pytest.LogCaptureFixture) -> None:
    loop = ControlLoop(default_config())
    sims = [Simulator(SimConfig(ground="concrete", seed=1)), Simulator(SimConfig(ground="concrete", seed=2))]
    with caplog.at_level(logging.WARNING, logger="bridge.loop"):
        changes = loop.status_changes
        _run(loop, sims, 2.0)
    warned = [r.message for r in caplog.records if "second sender" in r.message]
    assert warned and len(warned) == len(set(warned)), "each message once"
    assert any("TrackSpeeds" in w for w in warned)
    assert loop.status_changes > changes, "a new warning publishes the status"
    assert set(loop.status()["warnings"]) == set(warned)
    assert loop.telemetry(2.0)["warnings"] == loop.status()["warnings"]
    assert "[warning: a second sender of TrackSpeeds" in format_status("crawler1", loop.status())


def test_a_single_crawler_losing_frames_is_no_second_sender() -> None:
    loop = ControlLoop(default_config())
    lossy = Simulator(SimConfig(ground="concrete", seed=1, faults=(Corrupt(0.2),)))
    _run(loop, [lossy], 5.0)
    assert loop.frames["crc"] > 100 and loop.frames["skipped_counter"] > 10, loop.frames
    assert loop.status()["warnings"] == []


def test_no_crawler_heard_is_warned_once_and_cleared_when_it_speaks(caplog: pytest.LogCaptureFixture) -> None:
    loop = ControlLoop(default_config())
    with caplog.at_level(logging.WARNING, logger="bridge.loop"):
        k = _run(loop, [], NO_CRAWLER_S + 0.5)
        _run(loop, [], 1.0, start=k)
    assert [r.message for r in caplog.records if "no crawler" in r.message] == [
        f"no crawler heard on the bus for more than {NO_CRAWLER_S:g} s"]
    assert loop.status()["warnings"]
    sim = Simulator(SimConfig(ground="concrete", seed=1))
    sim.run_until(k * PERIOD)  # the crawler starts now
    _run(loop, [sim], 0.5, start=k + round(1.0 / PERIOD))
    assert loop.status()["warnings"] == []


@pytest.mark.parametrize("phase", [0, 7])
def test_two_senders_in_phase_or_not_are_a_second_sender_within_a_few_frames(phase: int) -> None:
    """The doctor's tracker: in phase (0, 0, 1, 1, ...) too, as `vtrack doctor` judges it."""
    watch = SenderWatch(silent_s=1.0)
    for k in range(2 * ALTERNATIONS + 2):
        watch.observe("TrackSpeeds", k % 16)
        watch.observe("TrackSpeeds", (k + phase) % 16)
    assert watch.check(0.0) == [
        "a second sender of TrackSpeeds on the bus (two interleaved counter sequences)"]


def test_one_sender_losing_and_repeating_frames_for_long_is_no_second_sender() -> None:
    rng = random.Random(1)
    watch = SenderWatch(silent_s=1.0)
    for k in range(50_000):
        if rng.random() < 0.5:
            continue  # lost
        for _ in range(2 if rng.random() < 0.02 else 1):  # or replayed
            watch.observe("TrackSpeeds", k % 16)
    assert watch.check(0.0) == []
