"""The loop thread's real-time measures through the real system calls, permitted and refused (no mocks
of the OS): each refusal is one warning naming its configuration key, and the process runs on."""

from __future__ import annotations

import gc
import json
import os
import shutil
import subprocess
import sys

import pytest

from bridge.config import ConfigError, load_config
from bridge.realtime import SlackCollector
from bridge.sensor_gaps import slower_than_firmware
from harness.testbench import TOLERANT_SENSORS_TOML

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Applies [realtime] from the TOML in argv[1] to a fresh thread, as the service does to its loop thread,
# and prints what was achieved and the thread's policy as the kernel reports it.
APPLY = """
import json, logging, os, sys, threading
from bridge.config import load_config
from bridge.realtime import apply
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
out = {}
def loop_thread():
    state = apply(load_config(text=sys.argv[1]).realtime)
    out.update(state.as_dict(), kernel_policy=os.sched_getscheduler(0),
               kernel_priority=os.sched_getparam(0).sched_priority,
               kernel_cpus=sorted(os.sched_getaffinity(0)))
thread = threading.Thread(target=loop_thread)
thread.start()
thread.join()
out["main_policy"] = os.sched_getscheduler(0)
out["main_priority"] = os.sched_getparam(0).sched_priority
print(json.dumps(out))
"""


def _apply(toml: str, prefix: tuple[str, ...] = ()) -> tuple[dict, list[str]]:
    proc = subprocess.run([*prefix, sys.executable, "-c", APPLY, toml], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT}, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), [line for line in proc.stderr.splitlines() if line]


def _fifo_permitted() -> bool:
    """Whether this machine lets a process here use SCHED_FIFO (root, CAP_SYS_NICE or RLIMIT_RTPRIO)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=60).returncode == 0


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_permitted_the_loop_thread_runs_fifo_pinned_the_others_below_with_memory_locked() -> None:
    state, stderr = _apply("[realtime]\npriority = 10\nthreads_priority = 5\ncpu_affinity = [0]\n"
                           "lock_memory = true\n")
    assert state["refused"] == [] and not stderr, stderr
    assert state["policy"] == "FIFO" and state["priority"] == 10 and state["memory_locked"]
    assert state["kernel_policy"] == os.SCHED_FIFO and state["kernel_priority"] == 10
    assert state["cpus"] == state["kernel_cpus"] == [0]
    assert (state["main_policy"], state["main_priority"]) == (os.SCHED_FIFO, 5), "the other threads below"
    state, _ = _apply("[realtime]\npriority = 10\nthreads_priority = 0\n")
    assert state["kernel_policy"] == os.SCHED_FIFO and state["main_policy"] == os.SCHED_OTHER


def test_a_priority_and_cpus_the_kernel_refuses_are_one_warning_each_naming_the_key() -> None:
    state, stderr = _apply("[realtime]\npriority = 150\ncpu_affinity = [4096]\nlock_memory = false\n")
    assert state["policy"] == "OTHER" and state["kernel_policy"] == os.SCHED_OTHER
    assert state["kernel_cpus"] == sorted(os.sched_getaffinity(0)), "runs on where it was"
    assert len(stderr) == 2 and all(line.startswith("WARNING realtime.") for line in stderr), stderr
    assert "realtime.cpu_affinity = [4096] refused by the system (Invalid argument)" in stderr[0]
    assert "realtime.priority = 150 refused by the system (Invalid argument)" in stderr[1]
    assert len(state["refused"]) == 2


@pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0,
                    reason="needs root and setpriv (util-linux) to drop CAP_SYS_NICE and CAP_IPC_LOCK")
def test_without_the_capabilities_fifo_and_mlockall_are_refused_and_it_runs_on() -> None:
    """What a unit without LimitRTPRIO=/LimitMEMLOCK= gets: EPERM and ENOMEM from the kernel."""
    drop = ("setpriv", "--bounding-set=-sys_nice,-ipc_lock", "--inh-caps=-sys_nice,-ipc_lock")
    prlimit = ("prlimit", "--rtprio=0", "--memlock=65536") if shutil.which("prlimit") else ()
    state, stderr = _apply("[realtime]\npriority = 50\nlock_memory = true\n", (*prlimit, *drop))
    assert state["policy"] == "OTHER" and not state["memory_locked"]
    assert any("realtime.priority = 50 refused by the system (Operation not permitted)" in line
               for line in stderr), stderr
    assert any(line.startswith("WARNING realtime.lock_memory = True refused") for line in stderr), stderr


def test_a_gc_setting_of_the_wrong_type_is_an_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"'realtime.gc_in_slack' must be of type bool, got str 'yes'"):
        load_config(text='[realtime]\ngc_in_slack = "yes"\n')
    with pytest.raises(ConfigError, match=r"realtime.cpu_affinity must be a list of CPU numbers"):
        load_config(text='[realtime]\ncpu_affinity = ["one"]\n')
    with pytest.raises(ConfigError, match=r"realtime.priority must be >= 0"):
        load_config(text="[realtime]\npriority = -1\n")


def test_the_slack_collector_runs_the_due_generation_only_when_asked() -> None:
    collector = SlackCollector(enabled=True)
    try:
        collector.start()
        assert not gc.isenabled()
        durations = []
        for _ in range(2000):
            junk = [[] for _ in range(50)]
            junk.append(junk)  # a cycle only the collector frees
            durations.append(collector.collect())
        assert collector.collections[0] > 10 and collector.collections[1] >= 1, collector.collections
        assert sum(d > 0 for d in durations) == sum(collector.collections)
    finally:
        collector.stop()
        gc.unfreeze()
    assert gc.isenabled()


def test_a_dead_sensor_brakes_before_the_firmware_timeout_by_default_and_a_slower_config_is_named() -> None:
    defaults = load_config()
    assert slower_than_firmware(defaults.sensors, defaults.period_s) == []
    slow = load_config(text=TOLERANT_SENSORS_TOML)
    assert slower_than_firmware(slow.sensors, slow.period_s) == ["belts 420 ms", "gyro 420 ms"]
    with pytest.raises(ConfigError, match=r"sensors.hiccup_s must be finite and >= 0"):
        load_config(text="[sensors]\nhiccup_s = -0.1\n")
