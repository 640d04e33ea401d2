"""The shipped unit under a real systemd, in the vehicle guest: deploy/vtrack-bridge.service, /etc/vtrack
and the checkout with its .venv at /opt/vtrack installed as docs/bridge.md tells a user, can0 made by
systemd-networkd (a .netdev with Kind=vcan standing in for the adapter) and configured by
deploy/80-can.network, a crawler stand-in (vtrack-sim, socketcan on can0, SCHED_FIFO above the
service's threads as its own microcontroller would be).

One installation and start serve the module, in file order; each test judges one promise of the unit
from systemd's own view (systemctl show, its timestamps, the journal) and the kernel's (/proc), with
margins, no timing judged but "within RestartSec + margin" from systemd's timestamps."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from firmware_protocol.codec import decode_frame
from firmware_protocol.messages import CrawlerState, CrawlerStatus, Mode, MotorCommand
from station.recording import read_recording

OPT = Path("/opt/vtrack")
UNIT = "vtrack-bridge"
RUNS = Path("/var/lib/vtrack/runs")
CRAWLER_PRIORITY = 70  # above the service's loop (50) and threads (40), as the crawler's own processor
LOOP_PRIORITY, THREADS_PRIORITY = 50, 40  # [realtime] defaults, the unit's LimitRTPRIO=50
# The emulated guest starts a Python process in tens of seconds (TCG, ~5x slower than the host, and
# the host is shared): systemctl waits for READY up to the unit's TimeoutStartSec.
WAIT_S = 300.0
RESTART_MARGIN_S = 5.0
# can0 for the test: a virtual interface made by systemd-networkd, as a USB adapter's driver would.
VCAN_NETDEV = "[NetDev]\nName=can0\nKind=vcan\n"
# Emulated speed, not a finding: under TCG on a shared host the service's imports take longer than the
# unit's TimeoutStartSec=30s, and its first cycles longer than WatchdogSec=2s (a restart loop by the
# watchdog was seen); docs/bridge.md, "On a vehicle computer", gives the figures.
EMULATED_DROP_IN = "[Service]\nTimeoutStartSec=600s\nWatchdogSec=60s\n"


def sh(*argv: str, check: bool = True, timeout: float = WAIT_S) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(argv)}: exit {done.returncode}\n{done.stdout}{done.stderr}")
    return done


def show(*props: str) -> dict[str, str]:
    """systemctl show's properties of the unit."""
    out = sh("systemctl", "show", UNIT, "-p", ",".join(props)).stdout
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def wait_for(what: str, predicate, timeout: float = WAIT_S, every: float = 0.5):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def step(what: str) -> None:
    """Progress of the fixture, with the guest's uptime (the host sees it as the guest runs)."""
    print(f"[{float(Path('/proc/uptime').read_text().split()[0]):7.1f} s] {what}", flush=True)


def journal(*extra: str) -> str:
    return sh("journalctl", "-u", UNIT, "-o", "cat", "--no-pager", *extra).stdout


def crawler_frames(duration_s: float) -> list[can.Message]:
    """Every frame on can0 for a while (a socketcan bus of our own)."""
    frames = []
    with can.Bus(interface="socketcan", channel="can0") as bus:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is not None:
                frames.append(msg)
    return frames


def decoded(frames: list[can.Message], kind: type) -> list:  # type: ignore[type-arg]
    out = []
    for frame in frames:
        try:
            message = decode_frame(frame).message
        except ValueError:
            continue
        if isinstance(message, kind):
            out.append(message)
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[subprocess.Popen[bytes]]:
    """Installed as docs/bridge.md says, can0 up by systemd-networkd, the crawler stand-in running, the
    service started (systemctl start returns at READY=1)."""
    netdev = Path("/etc/systemd/network/10-can0-vcan.netdev")
    netdev.parent.mkdir(parents=True, exist_ok=True)
    netdev.write_text(VCAN_NETDEV)
    # docs/bridge.md, "systemd": the install commands, verbatim but for sudo.
    sh("install", "-m", "644", str(OPT / "deploy/vtrack-bridge.service"), "/etc/systemd/system/")
    sh("install", "-m", "644", str(OPT / "deploy/80-can.network"), "/etc/systemd/network/")
    sh("install", "-d", "/etc/vtrack")
    Path("/etc/vtrack/bridge.toml").write_text(sh(str(OPT / ".venv/bin/vtrack-bridge"),
                                                  "--print-default-config").stdout)
    shutil.copy(OPT / "deploy/zenoh-bridge-local.json5", "/etc/vtrack/zenoh.json5")
    sh("python", "-m", "compileall", "-q", str(OPT / "bridge"), str(OPT / "vtrack"),
       str(OPT / "firmware_protocol"))
    sh("systemctl", "daemon-reload")
    step("installed; starting systemd-networkd")
    sh("systemctl", "start", "dbus")  # networkctl asks networkd over D-Bus (multi-user has it running)
    sh("systemctl", "enable", "--now", "systemd-networkd")
    wait_for("can0 (systemd-networkd)", lambda: Path("/sys/class/net/can0").exists(), 120)
    wait_for("can0 up", lambda: "UP" in sh("ip", "link", "show", "can0").stdout.split(">")[0], 120)
    # The crawler stand-in runs from the host's path of the checkout, where the host compiled its numba core.
    checkout = os.environ.get("VTRACK_HOST_CHECKOUT", str(OPT))
    log = tmp_path_factory.mktemp("crawler") / "sim.log"
    env = {**os.environ, "PYTHONPATH": checkout, "CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "can0",
           "CAN_CONFIG": "{}"}
    sim = subprocess.Popen(["chrt", "-f", str(CRAWLER_PRIORITY), sys.executable, "-c",
                            "from sim.cli import main; main()"], cwd=checkout, env=env,
                           stdout=log.open("wb"), stderr=subprocess.STDOUT)
    step("can0 up; starting the crawler stand-in")
    wait_for("the crawler stand-in on can0", lambda: decoded(crawler_frames(1.0), CrawlerStatus), WAIT_S, 0)
    drop_in = Path(f"/etc/systemd/system/{UNIT}.service.d/emulated.conf")
    drop_in.parent.mkdir(parents=True, exist_ok=True)
    drop_in.write_text(EMULATED_DROP_IN)
    sh("systemctl", "daemon-reload")
    step(f"crawler stand-in up; starting {UNIT}")
    enabled = sh("systemctl", "enable", "--now", UNIT, check=False, timeout=900)
    assert enabled.returncode == 0, f"{enabled.stderr}\n{journal('-n', '60')}"
    props = {k: int(v) for k, v in show("ExecMainStartTimestampMonotonic",
                                        "ActiveEnterTimestampMonotonic").items()}
    ready_s = (props["ActiveEnterTimestampMonotonic"] - props["ExecMainStartTimestampMonotonic"]) / 1e6
    step(f"{UNIT} READY {ready_s:.1f} s after its exec (systemd's timestamps), "
         f"{int(props['ActiveEnterTimestampMonotonic']) / 1e6:.1f} s after the kernel started")
    yield sim
    sim.terminate()
    sim.wait(30)
    share = os.environ.get("VTRACK_VM_SHARE")
    if share:  # the whole boot's journal, for the docs' figures and a failure's cause
        Path(share, "journal.txt").write_text(sh("journalctl", "-b", "-o", "short-monotonic",
                                                 "--no-pager", check=False).stdout)


def test_start_reaches_ready_with_a_status_line(installed: subprocess.Popen[bytes]) -> None:
    props = show("ActiveState", "SubState", "StatusText", "Type", "NRestarts")
    assert (props["ActiveState"], props["SubState"]) == ("active", "running"), props
    assert props["StatusText"], "no STATUS= from the service"
    status = sh("systemctl", "status", UNIT, "--no-pager", "--full", check=False).stdout
    print(status)
    assert f'Status: "{props["StatusText"]}"' in status, "systemctl status shows no STATUS= line"


def _threads(pid: int) -> dict[int, tuple[int, int]]:
    """Thread id -> (policy, rt_priority) from /proc/PID/task/*/stat (fields 41 and 40)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        fields = task.joinpath("stat").read_text().rsplit(")", 1)[1].split()
        out[int(task.name)] = (int(fields[38]), int(fields[37]))
    return out


def test_loop_thread_is_fifo_and_memory_locked_within_the_limits(installed: subprocess.Popen[bytes]) -> None:
    pid = int(show("MainPID")["MainPID"])
    threads = _threads(pid)
    fifo = sorted(prio for policy, prio in threads.values() if policy == os.SCHED_FIFO)
    print(f"{len(threads)} threads, SCHED_FIFO priorities {fifo}")
    assert fifo.count(LOOP_PRIORITY) == 1, f"the loop thread at FIFO {LOOP_PRIORITY}: {threads}"
    assert max(fifo) <= LOOP_PRIORITY
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(re.findall(r"^(\w+):\s+(.*)$", status, re.M))
    print({k: fields[k] for k in ("Uid", "VmLck", "VmRSS", "VmSize", "Seccomp", "NoNewPrivs", "CapEff")})
    # mlockall's accounting counts whole locked mappings: at least what is resident.
    assert int(fields["VmLck"].split()[0]) >= int(fields["VmRSS"].split()[0]) // 2, "memory not locked"
    limits = Path(f"/proc/{pid}/limits").read_text()
    assert re.search(r"Max realtime priority\s+50\s+50", limits), limits
    assert re.search(r"Max locked memory\s+unlimited\s+unlimited", limits), limits
    # The filters hold: seccomp on (SystemCallFilter=), no new privileges, no capabilities.
    assert fields["Seccomp"] == "2" and fields["NoNewPrivs"] == "1" and int(fields["CapEff"], 16) == 0
    realtime = [line for line in journal().splitlines() if "real-time:" in line]
    print(realtime[-1:])
    assert realtime and "refused" not in realtime[-1] and "not locked" not in realtime[-1], realtime


def test_recordings_land_in_var_lib_vtrack_runs_under_the_dynamic_user(
        installed: subprocess.Popen[bytes]) -> None:
    pid = int(show("MainPID")["MainPID"])
    uid = int(re.search(r"^Uid:\s+(\d+)", Path(f"/proc/{pid}/status").read_text(), re.M).group(1))
    assert 61184 <= uid <= 65519, f"not a dynamic user: uid {uid}"
    runs = wait_for("a recording", lambda: sorted(RUNS.glob("*.rrd")), 120)
    print(sh("ls", "-ln", str(RUNS), "/var/lib/private/vtrack").stdout)
    assert RUNS.resolve().is_relative_to("/var/lib/private/vtrack")
    assert all(run.stat().st_uid == uid for run in runs), [(r, r.stat().st_uid) for r in runs]


def _restarted_after(old_pid: int) -> int:
    props = show("MainPID", "ActiveState")
    pid = int(props["MainPID"])
    return pid if pid not in (0, old_pid) and props["ActiveState"] == "active" else 0


def _seconds(span: str) -> float:
    """A systemd time span as systemctl show prints it ("1s", "100ms", "1min 30s")."""
    units = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0}
    return sum(float(n) * units[u] for n, u in re.findall(r"([0-9.]+)(us|ms|min|s)", span))


def test_kill_9_is_restarted_within_restart_sec_and_the_crawler_brakes_meanwhile(
        installed: subprocess.Popen[bytes]) -> None:
    before = show("MainPID", "NRestarts", "RestartUSec")
    old, restart_s = int(before["MainPID"]), _seconds(before["RestartUSec"])
    with can.Bus(interface="socketcan", channel="can0") as bus:
        os.kill(old, 9)

        def death() -> int:
            props = show("ExecMainPID", "ExecMainExitTimestampMonotonic")
            return int(props["ExecMainExitTimestampMonotonic"]) if props["ExecMainPID"] == str(old) else 0

        died_us = wait_for("systemd to see the kill", death, 30, 0.05)
        states = []
        end = time.monotonic() + 3.0  # the firmware brakes 200 ms after the last MotorCommand
        while time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is not None:
                states += [m.state for m in decoded([msg], CrawlerStatus)]
    print("crawler states after the kill:", [s.name for s in sorted(set(states))])
    assert CrawlerState.CMD_TIMEOUT in states, f"the crawler never braked (command timeout): {set(states)}"
    new = wait_for("the restarted service (READY)", lambda: _restarted_after(old))
    after = show("NRestarts", "ExecMainStartTimestampMonotonic")
    gap_s = (int(after["ExecMainStartTimestampMonotonic"]) - died_us) / 1e6
    print(f"pid {old} killed, pid {new} started {gap_s:.2f} s later (RestartSec {restart_s} s), {after}")
    assert int(after["NRestarts"]) == int(before["NRestarts"]) + 1
    assert restart_s <= gap_s <= restart_s + RESTART_MARGIN_S


def test_stop_brakes_and_leaves_a_readable_recording(installed: subprocess.Popen[bytes]) -> None:
    with can.Bus(interface="socketcan", channel="can0") as bus:
        stop = subprocess.Popen(["systemctl", "stop", UNIT])
        commands = []
        end = time.monotonic() + 60.0
        while stop.poll() is None and time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is not None:
                commands += decoded([msg], MotorCommand)
        assert stop.wait(60) == 0
    props = show("ActiveState", "Result", "ExecMainStatus", "ExecMainCode")
    print(props, f"last MotorCommands: {[c.mode.name for c in commands[-5:]]}")
    assert props["ActiveState"] == "inactive" and props["Result"] == "success", props
    assert commands and commands[-1].mode == Mode.BRAKE, [c.mode for c in commands[-10:]]
    newest = max(RUNS.glob("*.rrd"), key=lambda p: p.stat().st_mtime)
    recording = read_recording(newest)
    print(f"{newest.name}: {recording.t_first}..{recording.t_last} s, ends early: {recording.ends_early}")
    assert not recording.ends_early


def test_a_configuration_error_exits_2_without_a_restart_loop(installed: subprocess.Popen[bytes]) -> None:
    config = Path("/etc/vtrack/bridge.toml")
    good = config.read_text()
    config.write_text(good + "\n[nonsense]\nkey = 1\n")
    try:
        sh("systemctl", "reset-failed", UNIT, check=False)
        assert sh("systemctl", "start", UNIT, check=False).returncode != 0
        wait_for("the failed start", lambda: show("ActiveState")["ActiveState"] == "failed")
        restarts = show("NRestarts")["NRestarts"]
        time.sleep(3 * 1.0 + RESTART_MARGIN_S)  # several RestartSec: a restart loop would show
        props = show("ActiveState", "Result", "ExecMainStatus", "NRestarts")
        print(props, journal("-n", "3").strip().splitlines()[-3:])
        assert props["ExecMainStatus"] == "2" and props["Result"] == "exit-code", props
        assert props["ActiveState"] == "failed" and props["NRestarts"] == restarts, props
    finally:
        config.write_text(good)
        sh("systemctl", "reset-failed", UNIT, check=False)


def test_networkd_brings_up_can0_from_the_shipped_configuration(installed: subprocess.Popen[bytes]) -> None:
    done = sh("networkctl", "status", "can0", "--no-pager", check=False)
    status = done.stdout
    print(status, done.stderr)
    assert "80-can.network" in status, "80-can.network did not match can0"
    assert re.search(r"State: .*(configured|configuring)", status) or "carrier" in status, status
    print(sh("networkctl", "list", "--no-pager", check=False).stdout)
    networkd = sh("journalctl", "-u", "systemd-networkd", "-o", "cat", "--no-pager").stdout
    print("\n".join(line for line in networkd.splitlines() if "can" in line.lower() or "80-" in line))
    verify = sh("systemd-analyze", "verify", "/etc/systemd/system/vtrack-bridge.service", check=False)
    print(verify.stdout, verify.stderr)
    assert verify.returncode == 0, verify.stderr


def test_systemd_analyze_security(installed: subprocess.Popen[bytes]) -> None:
    out = sh("systemd-analyze", "security", UNIT, "--no-pager", check=False).stdout
    share = os.environ.get("VTRACK_VM_SHARE")
    if share:
        Path(share, "security.txt").write_text(out)
    print(out)
    score = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out)
    assert score, out
    assert float(score.group(1)) <= 2.0, score.group(0)
