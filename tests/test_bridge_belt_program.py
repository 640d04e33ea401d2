"""Open-loop belt programs: validation (vtrack.belts via the upload parser) and their execution by the real
control loop in lockstep with the simulator, with every safety of a trajectory, in telemetry and recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bridge.config import default_config
from bridge.loop import ControlLoop
from bridge.recorder import Recorder
from harness.lockstep import Lockstep
from sim.faults import EStop, Silence
from sim.simulator import SimConfig
from station.recording import read_recording
from vtrack.belts import BeltLimits, BeltProgram, belt_program_to_payload, parse_belt_program

CONCRETE = SimConfig(ground="concrete", seed=3)
LIMITS = BeltLimits(max_speed=1.0, max_accel=2.0, max_samples=1000)


def straight(speed: float = 0.2, hold: float = 1.0, dt: float = 0.01) -> dict:
    """Ramp up at 1 m/s^2, hold, ramp down; as an upload payload."""
    ramp = np.arange(0.0, speed, dt * 1.0)
    speeds = [*ramp, *[speed] * round(hold / dt), *ramp[::-1], 0.0]
    t = [round(dt * i, 6) for i in range(len(speeds))]
    return {"belts": {"t": t, "left": speeds, "right": speeds}}


def ready(ls: Lockstep) -> Lockstep:
    while ls.loop.not_ready() is not None:
        ls.step()
        assert ls.t < 5.0
    return ls


def refusal(payload: object) -> str:
    prepared = ControlLoop(default_config()).prepare_upload(json.dumps(payload))
    assert prepared.program is None and prepared.trajectory is None and prepared.error is not None
    return prepared.error


@pytest.mark.parametrize(("belts", "says"), [
    ({"t": [0, 1, 2], "left": [0.5, 1.2, 0], "right": [0.5, 0.5, 0]},
     "belts left[1] = 1.2 m/s exceeds the belt speed limit 1.0 m/s"),
    ({"t": [0, 0.1, 0.2], "left": [0.1, 0.1, 0], "right": [0.1, 0.6, 0]},
     "belts right[1]: a step of 0.500 m/s held 0.100 s needs 5.00 m/s^2, above the belt acceleration "
     "limit 2.0 m/s^2"),
    ({"t": [0, 0.5, 0.5], "left": [0, 0, 0], "right": [0, 0, 0]},
     "belts t must increase: t[2] = 0.5 s after t[1] = 0.5 s"),
    ({"t": [0.1, 0.5], "left": [0, 0], "right": [0, 0]}, "belts t[0] must be 0"),
    ({"t": [0, 1], "left": [0, "fast"], "right": [0, 0]},
     "belts left[1] must be a number, got string 'fast'"),
    ({"t": [0, 10**400], "left": [0, 0], "right": [0, 0]}, "belts t[1] is too large to be a number"),
    ({"t": [0, 1], "left": [0, 0]}, "needs exactly the columns t, left, right; missing: right"),
    ({"t": [0, 1], "left": [0], "right": [0, 0]}, "belts columns must have equal lengths"),
])
def test_belt_programs_over_the_limits_are_refused_naming_the_sample_and_the_limit(belts: dict,
                                                                                   says: str) -> None:
    assert says in refusal({"belts": belts})


def test_non_finite_oversized_and_mixed_payloads_are_refused() -> None:
    assert "belts right[1] = nan is not finite" in refusal(
        json.loads('{"belts": {"t": [0, 1], "left": [0, 0], "right": [0, NaN]}}'))
    big = {"t": list(range(100_001)), "left": [0] * 100_001, "right": [0] * 100_001}
    assert "belts column t has 100001 samples, more than the limit 100000" in refusal({"belts": big})
    assert 'a belt program payload has only the key "belts", got also \'frame\'' in refusal(
        {**straight(), "frame": "vehicle"})


def test_the_program_holds_each_sample_until_the_next_and_round_trips() -> None:
    program = parse_belt_program({"t": [0, 0.5, 1.0], "left": [0.2, 0.4, 0], "right": [0.1, 0.3, 0]}, LIMITS)
    assert program.at(0.0) == (0.2, 0.1) and program.at(0.49) == (0.2, 0.1) and program.at(0.5) == (0.4, 0.3)
    assert program.at(1.0) is None and program.duration == 1.0
    assert parse_belt_program(belt_program_to_payload(program)["belts"], LIMITS) == program
    assert isinstance(program, BeltProgram)
    # A step is judged over the time its new value is held: 0.8 m/s held 1.9 s needs only 0.42 m/s^2.
    parse_belt_program({"t": [0, 0.1, 2], "left": [0.1, 0.9, 0], "right": [0.1, 0.1, 0]}, LIMITS)


def test_a_belt_program_is_driven_open_loop_to_finished_and_marked(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path / "crawler1-20260101T000000Z.rrd", vehicle_id="crawler1",
                        strategy="predicted", batch_s=0.05)
    payload = straight()
    with Lockstep(CONCRETE, default_config(), "predicted", recorder=recorder, transport="direct") as ls:
        ready(ls)
        x0 = ls.sim.true_pose()[0]
        reply = ls.upload(payload)
        assert reply["accepted"] and reply["kind"] == "belts"
        ls.step()
        sample = json.loads(json.dumps(ls.loop.telemetry(ls.t), allow_nan=False))
        result = ls.run(ls.t + 5.0)
        x1 = ls.sim.true_pose()[0]
    recorder.close()
    assert [s for _, s in result.states] == ["IDLE", "TRACKING", "FINISHED"] and not result.faults
    program = sample["program"]
    assert program["kind"] == "belts" and program["id"] == reply["id"] and sample["state"] == "TRACKING"
    assert set(program["raw"]) == {"speeds", "ticks", "gyro", "accel", "velocity", "pose", "cmd"}
    assert program["raw"]["cmd"][-1][1:] == [0.0, 0.0]  # the ramp's first sample, open loop
    driving = [r for r in result.records if r.mode == 1]
    assert driving and all(r.desired is None and r.cmd_left == r.cmd_right for r in driving)
    assert max(r.cmd_left for r in driving) == pytest.approx(0.2, abs=1e-9)
    assert x1 - x0 == pytest.approx(0.24, rel=0.15)  # 1 s at 0.2 m/s plus the ramps, a little slip
    assert result.records[-1].mode == 2  # FINISHED: BRAKE
    events = read_recording(recorder.path).series["/events"]
    texts = [text for _, text in events.values]
    assert any(text.startswith(f"belt program {reply['id']} accepted (open loop)") for text in texts)


def test_stop_faults_and_stale_sensors_end_a_belt_program_braking() -> None:
    with Lockstep(CONCRETE, default_config(), "predicted", transport="direct") as ls:
        ready(ls)
        ls.upload(straight(hold=3.0))
        ls.run(ls.t + 0.5)
        ls.command({"command": "stop"})
        ls.step()
        assert ls.loop.state.name == "STOPPED" and ls.loop.last_cycle.mode == 2
        assert not ls.upload(straight())["accepted"]  # STOPPED until reset
    for fault in (EStop(start=2.5), Silence(("gyro",), start=2.5)):
        config = SimConfig(ground="concrete", seed=3, faults=(fault,))
        with Lockstep(config, default_config(), "predicted", transport="direct") as ls:
            ready(ls)
            ls.run(2.0)
            ls.upload(straight(hold=3.0))
            result = ls.run(ls.t + 3.0)
        assert result.final_state == "FAULT" and result.records[-1].mode == 2, fault
        assert result.faults, fault
