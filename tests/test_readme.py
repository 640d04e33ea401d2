"""The README's two-process block, run as it stands by bash: simulator, vehicle service, upload, stop, review.

The block is taken from README.md as written (nothing is edited); the test only gives it the
environment the README describes: CAN_PORT, a udp_multicast port of this test's own. The vehicle
service listens on the README's zenoh port, 127.0.0.1:7447: runs of this test on one machine (several
worktrees) take turns through a lock file, and the test skips when something else holds that port.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.testbench import ROOT, free_udp_port

pytestmark = pytest.mark.slow

SECTION = "### The simulator and the vehicle service as two processes"
ZENOH_PORT = 7447
LOCK = Path(tempfile.gettempdir()) / "vtrack-readme-test.lock"


def readme_block() -> str:
    """The first ```sh block after the two-process section's heading."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index(SECTION):]
    found = re.search(r"```sh\n(.*?)```", section, re.DOTALL)
    assert found is not None, "the two-process section has no sh block"
    return found.group(1)


@contextlib.contextmanager
def zenoh_port_of_our_own() -> Iterator[None]:
    """Hold the machine-wide lock of this test, with the README's zenoh port free."""
    with open(LOCK, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worktree's run of this test finishes first
        with socket.socket() as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(("127.0.0.1", ZENOH_PORT))
            except OSError:
                pytest.skip(f"127.0.0.1:{ZENOH_PORT}, the README's zenoh port, is in use by another program")
        yield


def test_the_two_process_block_runs_as_pasted(tmp_path: Path) -> None:
    venv = Path(sys.prefix)
    if not (venv / "bin" / "vtrack-bridge").exists():
        pytest.skip(f"the console scripts are not installed in {venv} (make .venv/.installed)")
    (tmp_path / ".venv").symlink_to(venv)  # the block calls .venv/bin/...: "at the top of the repository"
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "crawler1-20000101T000000Z.rrd").write_bytes(b"")  # an older run is not picked
    os.utime(tmp_path / "runs" / "crawler1-20000101T000000Z.rrd", (0, 0))
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["CAN_PORT"] = str(free_udp_port())
    with zenoh_port_of_our_own():
        done = subprocess.run(["bash", "-c", readme_block()], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=600)
    out, err = done.stdout, done.stderr
    report = f"exit {done.returncode}\n--- stdout\n{out}\n--- stderr\n{err[-4000:]}"
    assert done.returncode == 0, report  # the last command: the review of the newest recording
    accepted = re.search(r"^accepted by crawler1: trajectory (\S+),", out, re.MULTILINE)
    assert accepted, report  # not refused as "not ready", not unreachable: it waited for the vehicle
    trajectory = accepted.group(1)
    ended = re.search(rf"^(FINISHED|FAULT): trajectory {trajectory} (.*)$", out, re.MULTILINE)
    assert ended, report
    if ended.group(1) == "FAULT":  # a loaded machine stalls vtrack-sim past the default 50 ms timeouts;
        assert "silent beyond their timeout" in ended.group(2), report  # then the service must brake
    # Both processes were stopped by the block's kill, and the service braked first.
    assert "vtrack-sim: INFO stopped at" in err and "stopping: braking the crawler" in err, report
    # The review read the recording of this run, not the older file in runs/.
    recordings = [p for p in (tmp_path / "runs").glob("*.rrd") if p.stat().st_size > 0]
    assert len(recordings) == 1, report
    assert recordings[0].name in out and trajectory in out.split(recordings[0].name, 1)[1], report
    assert "Traceback" not in err, report
