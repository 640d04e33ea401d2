"""`vtrack upload` without a network: the payload it builds, the local validation, the run follower."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.errors import EXIT_ERROR, EXIT_REFUSED, CliError
from station.main import build_parser, main
from station.upload import Outcome, RunFollower, build_payload, check_locally, describe
from vtrack.paths import figure_eight
from vtrack.payload import trajectory_to_payload


def write_csv(path: Path, columns: dict[str, Any]) -> Path:
    names = ("t", "x", "y", "theta", "v", "omega")
    rows = zip(*(columns[n] for n in names), strict=True)
    lines = [",".join(names), *(",".join(repr(float(v)) for v in row) for row in rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def eight() -> dict[str, Any]:
    return trajectory_to_payload(figure_eight(1.0, 0.2))


def payload_of(*argv: str) -> dict[str, Any]:
    return json.loads(build_payload(build_parser().parse_args(["upload", *argv])))


def test_a_csv_file_becomes_the_samples_payload(tmp_path: Path, eight: dict[str, Any]) -> None:
    path = write_csv(tmp_path / "eight.csv", eight["samples"])
    assert payload_of(str(path)) == {"samples": eight["samples"]}
    assert payload_of(str(path), "--frame", "vehicle") == {"samples": eight["samples"], "frame": "vehicle"}


def test_an_unknown_frame_is_refused_naming_the_valid_ones(tmp_path: Path) -> None:
    path = tmp_path / "w.csv"
    path.write_text("x,y\n0,0\n1,0\n")
    with pytest.raises(CliError) as info:
        payload_of("--waypoints", str(path), "--speed", "0.2", "--frame", "robot")
    assert info.value.code == EXIT_REFUSED
    assert str(info.value) == "--frame must be one of world, vehicle, got 'robot'"


def test_a_json_file_is_sent_exactly_as_written(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text('{"waypoints": [[0, 0], [1, 0]],\n "speed": 0.2}')
    assert build_payload(build_parser().parse_args(["upload", str(path)])) == path.read_bytes()


def test_waypoints_with_a_speed(tmp_path: Path) -> None:
    path = tmp_path / "w.csv"
    path.write_text("x,y\n0,0\n1,0\n1,1\n")
    assert payload_of("--waypoints", str(path), "--speed", "0.25") == {
        "waypoints": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], "speed": 0.25}


@pytest.mark.parametrize(("argv", "message"), [
    ([], "give either a trajectory FILE or --waypoints FILE --speed V"),
    (["a.csv", "--waypoints", "w.csv", "--speed", "1"], "give either a trajectory FILE"),
    (["--waypoints", "w.csv"], "--waypoints needs --speed V"),
    (["a.csv", "--speed", "1"], "--speed goes with --waypoints"),
    (["a.txt"], "a.txt: unknown file type '.txt'; use .csv or .json"),
    (["a.json", "--frame", "vehicle"], "--frame is for CSV and waypoint files"),
    (["absent.csv"], "absent.csv: no such file"),
])
def test_contradictory_or_missing_inputs_are_one_line_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                             argv: list[str], message: str) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "w.csv").write_text("x,y\n0,0\n1,0\n")
    with pytest.raises(CliError) as info:
        build_payload(build_parser().parse_args(["upload", *argv]))
    assert info.value.code == EXIT_ERROR and message in str(info.value)


def test_the_local_check_accepts_what_the_vehicle_accepts(eight: dict[str, Any]) -> None:
    trajectory = check_locally(json.dumps(eight).encode(), None)
    assert trajectory.duration == pytest.approx(eight["samples"]["t"][-1])


@pytest.mark.parametrize(("change", "message"), [
    (lambda s: s["v"].__setitem__(3, 0.0), "sample 3: v = 0.0 m/s must be > 0"),
    (lambda s: s["t"].__setitem__(5, s["t"][4]), "sample 5: t = 0.04 s must be greater than the previous"),
    (lambda s: s.__setitem__("v", [5.0] * len(s["v"])), "sample 0: v = 5.0 m/s exceeds the speed limit"),
])
def test_the_local_check_refuses_with_the_vehicles_reason(eight: dict[str, Any], change: Any,
                                                          message: str) -> None:
    samples = {k: list(v) for k, v in eight["samples"].items()}
    change(samples)
    with pytest.raises(CliError) as info:
        check_locally(json.dumps({"samples": samples}).encode(), None)
    assert info.value.code == EXIT_REFUSED
    text = str(info.value)
    assert text.startswith("refused locally (not sent): ") and message in text


def test_malformed_json_is_refused_with_its_line_and_column(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"samples":\n  {"t": [0, 1,]}}')
    assert main(["upload", str(path), "--connect", "tcp/127.0.0.1:9"]) == EXIT_REFUSED
    err = capsys.readouterr().err
    assert err.startswith("vtrack upload: error: refused locally (not sent):") and "line 2" in err
    assert err.count("\n") == 1


def test_a_bad_bridge_configuration_is_named(tmp_path: Path, eight: dict[str, Any]) -> None:
    config = tmp_path / "bridge.toml"
    config.write_text("[trajectory]\nx_o_bound = -1.0\n")
    with pytest.raises(CliError) as info:
        check_locally(json.dumps(eight).encode(), str(config))
    assert info.value.code == EXIT_ERROR and "x_o_bound" in str(info.value)


def telemetry(trajectory_id: str | None, state: str = "TRACKING", progress: float = 0.5,
              error: tuple[float, float] | None = (0.0, 0.0)) -> dict[str, Any]:
    return {"state": state, "trajectory_id": trajectory_id, "progress": progress, "reason": "",
            "error": None if error is None else {"x": error[0], "y": error[1], "theta": 0.0}}


def test_the_follower_ignores_what_came_before_its_trajectory_and_ends_on_finished() -> None:
    follower = RunFollower("0002-b", duration=10.0)
    assert follower.feed("telemetry", telemetry("0001-a", error=(5.0, 5.0))) is None
    assert follower.feed("telemetry", telemetry("0002-b", progress=0.25, error=(0.03, 0.04))) is None
    assert follower.progress_s == pytest.approx(2.5)
    assert follower.feed("telemetry", telemetry("0002-b", error=None)) is None
    assert follower.feed("telemetry", telemetry("0002-b", error=(0.0, 0.01))) is None
    end = {"state": "FINISHED", "trajectory_id": "0002-b", "reason": "end reached"}
    outcome = follower.feed("status", end)
    assert outcome == Outcome("FINISHED", "end reached", math.sqrt((0.05**2 + 0.01**2) / 2), 0.05, 2)
    assert follower.progress_s == 10.0


@pytest.mark.parametrize(("message", "state", "reason"), [
    ({"state": "STOPPED", "trajectory_id": "0002-b", "reason": "stop command"}, "STOPPED", "stop command"),
    ({"state": "FAULT", "trajectory_id": "0002-b", "reason": "belts silent"}, "FAULT", "belts silent"),
    ({"state": "TRACKING", "trajectory_id": "0003-c", "reason": ""}, "REPLACED",
     "trajectory 0003-c took over"),
    ({"state": "IDLE", "trajectory_id": None, "reason": "reset command"}, "REPLACED", "IDLE: reset command"),
])
def test_the_follower_reports_runs_that_did_not_finish(message: dict[str, Any], state: str,
                                                       reason: str) -> None:
    follower = RunFollower("0002-b", duration=10.0)
    follower.feed("telemetry", telemetry("0002-b", error=(0.02, 0.0)))
    outcome = follower.feed("status", message)
    assert outcome is not None and (outcome.state, outcome.reason, outcome.samples) == (state, reason, 1)


def test_the_follower_ignores_a_message_older_than_its_run_that_arrives_late() -> None:
    """Telemetry and status come through separate subscribers and may be delivered out of order:
    an IDLE sample sent before the acceptance (older vehicle time) must not end the run."""
    follower = RunFollower("0002-b", duration=10.0)
    assert follower.feed("status", {"t": 5.00, "state": "TRACKING", "trajectory_id": "0002-b"}) is None
    late = {"t": 4.99, "state": "IDLE", "trajectory_id": None, "reason": "started"}
    assert follower.feed("telemetry", late) is None
    assert follower.feed("telemetry", {**telemetry("0002-b", error=(0.01, 0.0)), "t": 5.05}) is None
    newer_reset = {"t": 6.0, "state": "IDLE", "trajectory_id": None, "reason": "reset command"}
    outcome = follower.feed("status", newer_reset)
    assert outcome is not None and outcome.state == "REPLACED"


@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1, max_size=50))
def test_the_follower_rms_is_that_of_the_telemetry_errors(errors: list[tuple[float, float]]) -> None:
    follower = RunFollower("x", duration=1.0)
    for e in errors:
        follower.feed("telemetry", telemetry("x", error=e))
    outcome = follower.feed("telemetry", telemetry("x", state="FINISHED"))
    assert outcome is not None and outcome.samples == len(errors)
    distances = [math.hypot(*e) for e in errors]
    assert outcome.rms_m == pytest.approx(math.sqrt(sum(d * d for d in distances) / len(distances)))
    assert outcome.max_m == max(distances)


def test_describe() -> None:
    assert describe(Outcome("FINISHED", "end reached", 0.0123, 0.0456, 120), "0001-a") == (
        "FINISHED: trajectory 0001-a (end reached); RMS position error 1.23 cm, max 4.56 cm over 120 "
        "telemetry samples (the vehicle's estimate)")
    assert describe(Outcome("FAULT", "", None, None, 0), "0001-a") == (
        "FAULT: trajectory 0001-a; no tracking-error samples in the telemetry")
