"""A Linux guest with SocketCAN for the tests: Debian's kernel under QEMU over a snapshot of this machine.

    .venv/bin/python tools/vm.py shell               # a root shell in the guest (vcan0 is up; exit leaves)
    .venv/bin/python tools/vm.py run 'candump -h'    # one command; its output and exit code
    .venv/bin/python tools/vm.py pytest tests/guest/test_socketcan.py -x   # guest tests by hand
    .venv/bin/python tools/vm.py pytest --vehicle -x  # the vehicle guest's: systemd as PID 1

The host kernel of the test machines has no SocketCAN. virtme-ng (PyPI, the `vng` command) boots an
installed kernel (Debian's linux-image-amd64, with vcan, slcan and can-raw modules) with this machine's
root filesystem as its root, copy-on-write: /etc, /usr, /var, /tmp, ... are tmpfs overlays in the guest,
everything else (the checkout and its .venv) read-only, and one shared directory (`share`) writable,
through which scripts go in and results come back. Networking: vng's default, QEMU's `-net none`: the
guest has its own loopback and nothing else (zenoh tests listen on the guest's 127.0.0.1).

The crawler stand-in runs here on the host and reaches the guest as a USB-CAN adapter of the slcan kind
(CrawlerLine): the guest's can0 is a real slcan interface. KVM hangs on the project's machines (nested
virtualisation), so the guest runs under TCG, ~12x slower for Python, unless VTRACK_VM_KVM=1; the
guest tests run only with VTRACK_VM=1 (tests/test_vm.py). A boot costs
1-4 min on a loaded 2-core machine (most of it virtme-ng's init: systemd-tmpfiles and udev over 9p),
and the first imports over
9p are slow (`import numpy` 47 s at a host load of 14), so the tests boot once for all of tests/guest
and run pytest inside (`pytest_in_guest`).
Needs qemu-system-x86_64 (Debian qemu-system-x86), linux-image-amd64, kmod, can-utils, busybox-static,
file (`VTRACK_VM=1 bash .ci/run` installs them) and virtme-ng (the dev extra); `missing()` says what is
not there.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run as a script: the checkout's packages
from harness.testbench import free_tcp_port, realtime_process, sim_command  # noqa: E402

CAN_MODULES = ("vcan", "slcan", "can-raw")
MEMORY = "2G"
CPUS = 2
BOOT_TIMEOUT_S = 600.0  # a boot alone takes up to ~3 min on a loaded 2-core machine
GUEST_TEST_TIMEOUT_S = 1500  # pytest-timeout inside the guest (a module's bench starts in minutes)
GUEST_BASETEMP = "/tmp/vtrack-pytest"  # the guest tests' directories, in the guest's RAM
RESULT = "exit-code"  # file in the share holding the script's exit code
APT_PACKAGES = "qemu-system-x86 linux-image-amd64 kmod can-utils busybox-static file"
# Inside the guest: the service and the tests find the checkout and its .venv like on the host. The
# checkout is read-only there, and numba refuses to cache where it cannot write; under TCG compiling
# the simulator's core takes minutes. It is compiled on the host for a generic CPU (`prepare`) into a
# cache under /var/tmp (a writable overlay in the guest, left alone at boot), and the guest (QEMU's
# "max" CPU, another name) asks numba for that generic code there.
NUMBA_GENERIC = {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": "/var/tmp/vtrack-vm-numba"}
GUEST_ENV = {"PYTHONDONTWRITEBYTECODE": "1", "VTRACK_IN_GUEST": "1", **NUMBA_GENERIC}


@dataclass(frozen=True)
class Machine:
    """What boots a guest: the vng command and an installed kernel with SocketCAN modules."""

    vng: Path
    kernel: Path
    release: str
    kvm: bool

    def command(self, script: Path, share: Path, *, interactive: bool = False,
                root_disk: Path | None = None, crawler_port: int | None = None) -> list[str]:
        """vng's command line: this kernel, no network but loopback, `share` writable, `script` run.

        root_disk: boot that disk (the vehicle image's copy-on-write overlay) with systemd as PID 1
        instead of the snapshot; its boot job (tools/vehicle-guest-run.sh) runs share/guest-script.sh.
        crawler_port: the USB-CAN adapter's serial line (CrawlerLine) as the guest's virtio console,
        its host end a server on this loopback TCP port."""
        argv = [str(self.vng), "--run", str(self.kernel), "--cpus", str(CPUS), "--memory", MEMORY,
                "--force-9p", "--rwdir", str(share)]
        if not self.kvm:
            argv.append("--disable-kvm")
        # vng gives each of its 7 virtio serial ports a controller of its own, each with 31 ports' worth
        # of virtqueues: 453 eventfds, all polled by QEMU's main loop on every event, which then took a
        # whole host core and served 9p and the crawler's line late. Two ports per controller suffice.
        opts = "-global virtio-serial-pci.max_ports=2"
        if crawler_port is not None:
            opts += (f" -chardev socket,id=crawler,host=127.0.0.1,port={crawler_port},server=on,wait=off"
                     " -device virtio-serial-pci,id=crawlerline"
                     " -device virtconsole,chardev=crawler,name=crawler")
        if root_disk is not None:  # the vehicle guest as its runs verified it (these options untried there)
            return [*argv, "--systemd", "--root-disk", str(root_disk), "--root-fstype", "ext4", "--rw",
                    "--append", VEHICLE_BOOT]
        argv.append(f"--qemu-opts={opts}")
        return [*argv, "--exec", f"sh {shlex.quote(str(script))}"] if not interactive else argv


# The vehicle guest (docs/bridge.md "On a vehicle computer"): systemd as PID 1 on an image of its own,
# Debian's packages and the checkout installed at /opt/vtrack with a .venv of Debian's python3 (the
# host's snapshot boots every unit this machine has, for minutes, and its /.dockerenv makes systemd
# believe it runs in a container, ignoring the kernel command line). Built once per inputs into the
# cache (~5 min: mmdebstrap and the lock's wheels), booted through a copy-on-write overlay per run.
VEHICLE_SCRIPT = REPO / "tools" / "vehicle-image.sh"
VEHICLE_INPUTS = ("tools/vehicle-image.sh", "tools/vehicle-guest-run.sh", "requirements.lock",
                  "pyproject.toml", "Makefile")
VEHICLE_TOOLS = {"mmdebstrap": "mmdebstrap", "mke2fs": "e2fsprogs", "qemu-img": "qemu-utils"}
VEHICLE_CHECKOUT = Path("/opt/vtrack")
VEHICLE_IMAGE_SIZE = "4G"
VEHICLE_BUILD_TIMEOUT_S = 1200  # ~5 min here; Debian's mirror and PyPI may be slower
VEHICLE_BOOT = ("panic=-1 systemd.run=/usr/local/sbin/vtrack-guest-run "
                "systemd.run_success_action=poweroff-force systemd.run_failure_action=poweroff-force")


# The crawler stand-in of the snapshot guest runs here on the host, outside the guest, as a crawler's
# microcontroller is outside the vehicle computer: under TCG, inside the guest, it ran at 0.4-0.8x real
# time and took the emulated CPUs from the service (docs/bridge.md, "On a vehicle computer"). It reaches
# the guest as a USB-CAN adapter of the slcan kind does (Lawicel ASCII over a serial line, as CANable
# or USBtin): vtrack-sim speaks python-can's slcan interface on the host end of a QEMU virtio console,
# and in the guest slcand attaches its end (/dev/hvc0) to the kernel's slcan driver as can0.
CRAWLER_TTY = "/dev/hvc0"
CRAWLER_IFACE = "can0"
CRAWLER_BITRATE = 500_000
CRAWLER_PRIORITY = 70  # SCHED_FIFO on the host: its own processor, as a crawler's firmware has
# `sh $VTRACK_VM_SHARE/adapter.sh plug|unplug`: the adapter plugged in (slcand, a new can0, up) or
# pulled out (slcand stopped, can0 gone), for the prologue and the fault tests alike.
ADAPTER_SCRIPT = f"""case "$1" in
plug)
    slcand -o -s6 {CRAWLER_TTY} {CRAWLER_IFACE} || exit 1
    for _ in $(seq 100); do [ -e /sys/class/net/{CRAWLER_IFACE} ] && break; sleep 0.1; done
    ip link set {CRAWLER_IFACE} up ;;
unplug)
    pkill -x slcand
    for _ in $(seq 100); do [ -e /sys/class/net/{CRAWLER_IFACE} ] || break; sleep 0.1; done
    [ ! -e /sys/class/net/{CRAWLER_IFACE} ] ;;
*) echo "usage: adapter.sh plug|unplug" >&2; exit 2 ;;
esac
"""
# The guest's clock set from this machine's (the guest's RTC has whole seconds): the mtime the host's
# filesystem gives a file the guest creates in the share, against the guest's clock around it. The
# stand-in's truth rows carry this machine's Unix time, the service's telemetry the guest's.
CLOCK_SYNC = """import os, sys, time
path = os.path.join(os.environ["VTRACK_VM_SHARE"], ".clock")
before = time.time_ns(); open(path, "w").close(); host = os.stat(path).st_mtime_ns; after = time.time_ns()
offset = host - (before + after) // 2
time.clock_settime_ns(time.CLOCK_REALTIME, time.time_ns() + offset)
print(f"guest clock set by {offset / 1e6:+.1f} ms (+-{(after - before) / 2e6:.1f} ms)", file=sys.stderr)
"""


class CrawlerLine:
    """The host end of the guest's USB-CAN adapter: vtrack-sim on python-can's slcan interface, started
    when the guest has plugged the adapter in (share/crawler/request, so that no frames pile up in a
    console nobody reads) and stopped after the guest. Its truth CSV and log are in share/crawler."""

    def __init__(self, share: Path) -> None:
        self.dir = share / "crawler"
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "request").unlink(missing_ok=True)
        self.port = free_tcp_port()
        self.sim: subprocess.Popen[bytes] | None = None
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="crawler-line", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _serve(self) -> None:
        while not (self.dir / "request").exists():
            if self._done.wait(0.2):
                return
        env = {**os.environ, "CAN_INTERFACE": "slcan", "CAN_CHANNEL": f"socket://127.0.0.1:{self.port}",
               "CAN_CONFIG": f'{{"bitrate": {CRAWLER_BITRATE}}}', "PYTHONPATH": str(REPO)}
        log_path = self.dir / "sim.log"
        with open(log_path, "wb") as log:
            argv = sim_command("--truth", str(self.dir / "truth.csv"))
            self.sim = subprocess.Popen(argv, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        # Raised to real time once its bus is open (its threads exist then), not during its imports.
        while b"running on" not in log_path.read_bytes() and self.sim.poll() is None:
            if self._done.wait(0.1):
                return
        done = realtime_process(self.sim.pid, CRAWLER_PRIORITY)
        print(f"vm: crawler stand-in on the adapter's line, {done}", file=sys.stderr)

    def stop(self) -> None:
        self._done.set()
        self._thread.join()
        if self.sim is not None and self.sim.poll() is None:
            self.sim.terminate()
            try:
                self.sim.wait(10)
            except subprocess.TimeoutExpired:
                self.sim.kill()
                self.sim.wait()


def cache_dir() -> Path:
    """Where expensive artefacts (the vehicle image) are kept between runs: $VTRACK_VM_CACHE, or
    $XDG_CACHE_HOME/vtrack-vm (~/.cache/vtrack-vm)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(os.environ.get("VTRACK_VM_CACHE") or Path(base) / "vtrack-vm")


def vehicle_missing() -> str | None:
    """Why the vehicle guest cannot boot here, in one line; None when it can."""
    reason = missing()
    if reason:
        return reason
    for tool, package in VEHICLE_TOOLS.items():
        if shutil.which(tool) is None:
            return f"{tool} not installed (Debian: apt-get install {package}), needed for the vehicle image"
    if os.geteuid() != 0:
        return "the vehicle image is built as root (mmdebstrap, chroot)"
    return None


def vehicle_image() -> Path:
    """The vehicle image (ext4) for the current inputs, built into the cache when it is not there."""
    digest = hashlib.sha256(f"{sys.version_info[:2]}".encode())
    for name in VEHICLE_INPUTS:
        digest.update((REPO / name).read_bytes())
    cache = cache_dir()
    image = cache / f"vehicle-{digest.hexdigest()[:16]}.ext4"
    if image.exists():
        return image
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="build-", dir=cache) as scratch:
        root, disk = Path(scratch) / "root", Path(scratch) / "disk.ext4"
        for argv in ([str(VEHICLE_SCRIPT), str(REPO), str(root)],
                     ["mke2fs", "-q", "-t", "ext4", "-L", "vehicle", "-d", str(root), str(disk),
                      VEHICLE_IMAGE_SIZE]):
            done = subprocess.run(argv, capture_output=True, text=True, timeout=VEHICLE_BUILD_TIMEOUT_S)
            if done.returncode != 0:
                raise RuntimeError(f"vehicle image: {argv[0]} failed:\n{(done.stdout + done.stderr)[-4000:]}")
        for old in cache.glob("vehicle-*.ext4"):
            old.unlink()
        os.replace(disk, image)
    return image


def _checkout_tar(out: Path) -> None:
    """The checkout as it is now (tracked and new files, and the host-built firmware library) as a tar
    for the vehicle guest to install at /opt/vtrack and at the host's path (for the numba cache)."""
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                            cwd=REPO, capture_output=True, check=True).stdout.decode().split("\0")
    with tarfile.open(out, "w") as tar:
        for name in [*filter(None, listed), "build/libcrawler_fw.so"]:
            if (REPO / name).is_file():
                tar.add(REPO / name, arcname=name)


def _vehicle_prologue(share: Path) -> str:
    """Shell run first in the vehicle guest: the checkout installed over the image's /opt/vtrack (its
    .venv stays) and at the host's path (the crawler stand-in runs from there, where the host compiled
    its numba core), the numba cache, loopback, the CAN modules."""
    exports = " ".join(f"{k}={shlex.quote(v)}" for k, v in GUEST_ENV.items())
    q = shlex.quote
    numba = NUMBA_GENERIC["NUMBA_CACHE_DIR"]
    return (f"export {exports} PYTHONUNBUFFERED=1 VTRACK_VM_SHARE={q(str(share))} "
            f"VTRACK_HOST_CHECKOUT={q(str(REPO))} "
            f"PATH={q(str(VEHICLE_CHECKOUT / '.venv' / 'bin'))}:/usr/sbin:/usr/bin:/sbin:/bin\n"
            f"mkdir -p {q(str(REPO))} {q(numba)}\n"
            f"tar -C {q(str(VEHICLE_CHECKOUT))} -xf {q(str(share / 'checkout.tar'))}\n"
            f"tar -C {q(str(REPO))} -xf {q(str(share / 'checkout.tar'))}\n"
            f"tar -C {q(numba)} -xf {q(str(share / 'numba.tar'))}\n"
            f"cd {q(str(VEHICLE_CHECKOUT))}\n"
            "ip link set lo up\n"
            f"modprobe -a {' '.join(CAN_MODULES)}\n")


@dataclass(frozen=True)
class GuestResult:
    """A guest script's exit code and output (stdout and stderr), and the boot's wall time."""

    returncode: int
    output: str
    wall_s: float


def _kernel_with_can() -> tuple[Path, str] | str:
    """The newest /boot/vmlinuz-* whose /lib/modules has the SocketCAN modules, or why there is none."""
    kernels = sorted(Path("/boot").glob("vmlinuz-*"), key=lambda p: p.stat().st_mtime, reverse=True)
    if not kernels:
        return f"no kernel in /boot (Debian: apt-get install {APT_PACKAGES})"
    for kernel in kernels:
        release = kernel.name.removeprefix("vmlinuz-")
        modules = Path("/lib/modules") / release
        have = {p.name.split(".ko")[0] for p in modules.rglob("*.ko*")} if modules.is_dir() else set()
        if all(m.replace("-", "_") in have or m in have for m in CAN_MODULES) and os.access(kernel, os.R_OK):
            return kernel, release
    return f"no kernel in /boot has the modules {', '.join(CAN_MODULES)} in /lib/modules/RELEASE"


def find_vng() -> Path | None:
    """vng beside this Python (the project's .venv) or on PATH."""
    beside = Path(sys.executable).parent / "vng"
    found = beside if beside.exists() else shutil.which("vng")
    return Path(found) if found else None


def _static(binary: str) -> bool:
    """Whether an executable on PATH is statically linked, judged as virtme-ng judges its busybox
    (file(1), which it needs too)."""
    found = shutil.which(binary)
    if found is None or shutil.which("file") is None:
        return False
    kind = subprocess.run(["file", "-L", found], capture_output=True, text=True).stdout
    return "statically linked" in kind or "static-pie linked" in kind


def missing() -> str | None:
    """Why no guest can be booted here, in one line; None when everything is installed."""
    if shutil.which("qemu-system-x86_64") is None:
        return f"qemu-system-x86_64 not installed (Debian: apt-get install {APT_PACKAGES})"
    if find_vng() is None:
        return "vng not installed (virtme-ng, in the dev extra: make test installs it)"
    if shutil.which("file") is None:
        return "file(1) not installed, virtme-ng needs it (Debian: apt-get install file)"
    if not any(_static(name) for name in ("busybox-static", "busybox.static", "busybox")):
        return ("no statically linked busybox for virtme-ng's initramfs "
                "(Debian: apt-get install busybox-static)")
    kernel = _kernel_with_can()
    if isinstance(kernel, str):
        return kernel
    return None


def machine() -> Machine:
    """The Machine of this host (call `missing()` first)."""
    vng = find_vng()
    kernel = _kernel_with_can()
    assert vng is not None and not isinstance(kernel, str), missing()
    return Machine(vng, kernel[0], kernel[1], kvm=os.environ.get("VTRACK_VM_KVM") == "1")


def prepare() -> None:
    """On the host, before a boot: the simulator's numba core compiled into its cache for a generic CPU
    (seconds when cached already)."""
    warm = "from sim.simulator import SimConfig, Simulator; Simulator(SimConfig())"
    subprocess.run([sys.executable, "-c", warm], cwd=REPO, env={**os.environ, **NUMBA_GENERIC},
                   check=True, capture_output=True)


def _prologue(share: Path) -> str:
    """Shell run first in the guest: the checkout as working directory, its .venv first on PATH, the
    CAN modules loaded, the clock set from the host's, the crawler's adapter plugged in (can0 up) and
    the host asked to start the crawler on it."""
    exports = " ".join(f"{k}={shlex.quote(v)}" for k, v in GUEST_ENV.items())
    venv = REPO / ".venv" / "bin"
    (share / "adapter.sh").write_text(ADAPTER_SCRIPT)
    q = shlex.quote
    return (f"export {exports} VTRACK_VM_SHARE={q(str(share))} "
            f"VTRACK_CRAWLER_TRUTH={q(str(share / 'crawler' / 'truth.csv'))} "
            f"VTRACK_CRAWLER_IFACE={CRAWLER_IFACE} "
            f"PATH={q(str(venv))}:/usr/sbin:/usr/bin:/sbin:/bin\n"
            f"cd {q(str(REPO))}\n"
            "ip link set lo up\n"
            f"modprobe -a {' '.join(CAN_MODULES)}\n"
            f"python -c {q(CLOCK_SYNC)}\n"
            f"sh {q(str(share / 'adapter.sh'))} plug && mkdir -p {q(str(share / 'crawler'))} "
            f"&& : > {q(str(share / 'crawler' / 'request'))}\n")


def run(script: str, *, share: Path | None = None, timeout: float = 3 * GUEST_TEST_TIMEOUT_S,
        host: Machine | None = None, vehicle: bool = False) -> GuestResult:
    """Boot a guest, run `script` (sh) in it from the checkout, power off; its exit code and output.

    share: a host directory the guest may write (VTRACK_VM_SHARE in the script); a temporary one if
    None. vehicle: the vehicle guest (systemd as PID 1, the checkout installed at /opt/vtrack; call
    `vehicle_missing()` first) instead of the snapshot. A guest that does not finish within `timeout`
    is killed (returncode -9)."""
    host = host or machine()
    if vehicle:
        prepare()  # its crawler stand-in runs inside the guest
    with tempfile.TemporaryDirectory(prefix="vtrack-vm-") as scratch:
        share = share or Path(scratch)
        share.mkdir(parents=True, exist_ok=True)
        body = share / "guest-script.sh"
        log, code = share / "guest-output.txt", share / RESULT
        code.unlink(missing_ok=True)
        disk = None
        if vehicle:
            disk = Path(scratch) / "vehicle.qcow2"
            subprocess.run(["qemu-img", "create", "-q", "-f", "qcow2", "-F", "raw",
                            "-b", str(vehicle_image()), str(disk)], check=True)
            _checkout_tar(share / "checkout.tar")
            with tarfile.open(share / "numba.tar", "w") as tar:
                tar.add(NUMBA_GENERIC["NUMBA_CACHE_DIR"], arcname=".")
        prologue = _vehicle_prologue(share) if vehicle else _prologue(share)
        body.write_text(f"{prologue}( {script}\n) > {shlex.quote(str(log))} 2>&1 < /dev/null\n"
                        f"echo $? > {shlex.quote(str(code))}\n")
        env = {**os.environ, "PATH": f"{host.vng.parent}:{os.environ.get('PATH', '/usr/bin:/bin')}"}
        line = None if vehicle else CrawlerLine(share)
        start = time.monotonic()
        proc = subprocess.Popen(host.command(body, share, root_disk=disk,
                                             crawler_port=line.port if line else None),
                                cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            if line is not None:
                line.start()
            console, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # vng's own process group: qemu and its helpers
            console, _ = proc.communicate()
        finally:
            if line is not None:
                line.stop()
        wall = time.monotonic() - start
        output = log.read_text(errors="replace") if log.exists() else ""
        if code.exists() and code.read_text().strip().lstrip("-").isdigit():
            return GuestResult(int(code.read_text()), output, wall)
        console_text = console.decode(errors="replace")[-4000:]
        return GuestResult(-9 if proc.returncode in (None, -9) else 255,
                           f"{output}\n[the guest script did not finish; vng exit {proc.returncode}]\n"
                           f"{console_text}", wall)


def pytest_in_guest(args: list[str], share: Path, *, timeout: float = 3 * GUEST_TEST_TIMEOUT_S,
                    vehicle: bool = False) -> GuestResult:
    """One boot: the project's pytest with `args` (paths, options) inside the guest, its JUnit XML at
    share/junit.xml and its tests' directories (the benches' logs) under share/pytest.

    The tests work in the guest's own /tmp (RAM) and their directories are copied to the share at the
    end: every 9p request is served by QEMU's main loop, which the crawler's frames already keep busy,
    and the benches' logs, candump captures and recordings written through it slowed everything else
    reading over 9p (a `vtrack doctor` start took more than 4 min)."""
    args = [*args, "-p", "no:cacheprovider", "-o", "addopts=-ra -q", "-o", f"timeout={GUEST_TEST_TIMEOUT_S}",
            "--basetemp", GUEST_BASETEMP, "--junitxml", str(share / "junit.xml")]
    keep = f"cp -a {GUEST_BASETEMP} {shlex.quote(str(share / 'pytest'))}"
    return run(f"python -m pytest {shlex.join(args)}; code=$?; {keep}; exit $code", share=share,
               timeout=timeout, vehicle=vehicle)


def shell() -> int:
    """An interactive root shell in the guest (vng's console); `. SHARE/setup.sh` sets it up as the
    tests' guests are (checkout, .venv on PATH, CAN modules, vcan0 up)."""
    host = machine()
    with tempfile.TemporaryDirectory(prefix="vtrack-vm-") as scratch:
        setup = Path(scratch) / "setup.sh"
        vcan0 = "ip link add dev vcan0 type vcan && ip link set vcan0 up\n"
        setup.write_text(_prologue(Path(scratch)) + vcan0)
        print(f"vm: in the guest run `. {setup}` (checkout, .venv, the crawler on can0, vcan0); `exit` "
              "powers it off", file=sys.stderr)
        env = {**os.environ, "PATH": f"{host.vng.parent}:{os.environ.get('PATH', '/usr/bin:/bin')}"}
        line = CrawlerLine(Path(scratch))
        line.start()
        try:
            return subprocess.call(host.command(setup, Path(scratch), interactive=True,
                                                crawler_port=line.port), cwd=REPO, env=env)
        finally:
            line.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="VTRACK_VM_KVM=1 uses KVM (it hangs where virtualisation is "
                                            "nested); TCG otherwise.")
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("shell", help="an interactive root shell in the guest")
    one = sub.add_parser("run", help="run one shell command in the guest; its output and exit code")
    one.add_argument("command")
    tests = sub.add_parser("pytest", help="pytest inside the guest (arguments passed on)")
    tests.add_argument("args", nargs=argparse.REMAINDER)
    for each in (one, tests):
        each.add_argument("--share", type=Path, help="keep what the guest writes ($VTRACK_VM_SHARE) here")
        each.add_argument("--vehicle", action="store_true",
                          help="the vehicle guest: systemd as PID 1, vtrack installed at /opt/vtrack "
                               "(its image is built into the cache first when missing)")
    args = parser.parse_args(argv)
    reason = vehicle_missing() if getattr(args, "vehicle", False) else missing()
    if reason:
        print(f"vm: {reason}", file=sys.stderr)
        return 3
    if args.what == "shell":
        return shell()
    with tempfile.TemporaryDirectory(prefix="vtrack-vm-") as scratch:
        share = (args.share or Path(scratch)).resolve()
        if args.what == "run":
            result = run(args.command, share=share, vehicle=args.vehicle)
        else:
            default = "tests/guest_vehicle" if args.vehicle else "tests/guest"
            result = pytest_in_guest(args.args or [default], share, vehicle=args.vehicle)
    sys.stdout.write(result.output)
    print(f"[guest exit {result.returncode}, {result.wall_s:.0f} s with the boot]", file=sys.stderr)
    return result.returncode


if __name__ == "__main__":
    raise SystemExit(main())
