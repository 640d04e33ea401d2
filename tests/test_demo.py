"""`vtrack demo`: the real command runs the simulator with the real loop, prints its table and a recording
that exists (and that `vtrack review --summary` reads back); bad names are refused listing valid ones."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from station.main import main

ROOT = Path(__file__).resolve().parents[1]


def _vtrack(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "station.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120, check=False)


def test_demo_prints_the_table_and_an_existing_recording(tmp_path: Path) -> None:
    done = _vtrack("demo", "--duration", "4", cwd=tmp_path)  # the default scenario, log dir ./runs
    assert done.returncode == 0, done.stderr
    out = done.stdout
    rms = re.search(r"RMS position error\s+(\d+\.\d+) cm", out)
    assert rms is not None, out
    assert 0.0 < float(rms.group(1)) < 2.0  # the paper's method, 4 s into the figure-eight
    for row in ("max position error", "RMS heading error", "time", "faults  ", "result"):
        assert row in out
    assert re.search(r"faults\s+none", out)
    recording = re.search(r"^recording: (\S+\.rrd)$", out, re.MULTILINE)
    assert recording is not None, out
    path = tmp_path / recording.group(1)
    assert path.parent == tmp_path / "runs" and path.stat().st_size > 0
    assert f"vtrack review {recording.group(1)}" in out
    assert "tracking:" in done.stderr  # the progress bar
    summary = _vtrack("review", "--summary", str(path), cwd=tmp_path)
    assert summary.returncode == 0, summary.stderr
    assert "TRACKING" in summary.stdout


@pytest.mark.parametrize(("option", "name", "words"), [
    ("--scenario", "spiral", "unknown scenario 'spiral'; valid scenarios: circle, figure-eight, s-curve"),
    ("--controller", "magic", "unknown controller 'magic'; valid controllers: naive, pure-pursuit, fixed"),
])
def test_unknown_names_are_refused_listing_the_valid_ones(option, name, words, capsys, tmp_path) -> None:
    assert main(["demo", option, name, "--log-dir", str(tmp_path)]) == 2
    assert words in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_realtime_paces_by_the_wall_clock(capsys, tmp_path) -> None:
    started = time.monotonic()
    assert main(["demo", "--scenario", "slope", "--realtime", "--duration", "1.5",
                 "--log-dir", str(tmp_path)]) == 0
    elapsed = time.monotonic() - started
    assert elapsed >= 1.4  # never faster than real time (the lockstep alone runs ~20x faster)
    assert "not finished within the time limit" in capsys.readouterr().out
