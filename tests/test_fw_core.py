"""The firmware core (issue 14): the C and the Python reference agree bit for bit, and survive any frame."""

from __future__ import annotations

import importlib.util
import itertools
import logging
import math
import shutil
import subprocess
import sys
import types
from pathlib import Path

import can
import pytest

from firmware_protocol.codec import MESSAGE_IDS, FrameError, crc8_sae_j1850, decode, encode
from firmware_protocol.messages import CrawlerFault, ImuGyro, Mode, MotorCommand, OdomPose, TrackSpeeds
from sim import firmware_choice as choice
from sim.faults import EStop, MotorFault
from sim.firmware import CoreConfig, FirmwareCore, FirmwareParams, ReferenceCore, SensorInputs
from sim.sensors import SensorNoise
from tests.test_sim_support import Driver, make_sim
from vtrack.vehicle import DEFAULT_VEHICLE

REPO = Path(__file__).resolve().parent.parent
C_DIR = REPO / "firmware_protocol" / "c"
CC = shutil.which("cc") or shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wpedantic", "-Wdouble-promotion", "-O2"]
CMD_ID = MESSAGE_IDS[MotorCommand]
CONFIG = CoreConfig.of(DEFAULT_VEHICLE, FirmwareParams())
FUZZ_FRAMES = 100_000


def load_tool(name: str) -> types.ModuleType:
    """A script of tools/ as a module."""
    spec = importlib.util.spec_from_file_location(f"tools_{name}", REPO / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_core(kind: str) -> FirmwareCore:
    if kind == "python":
        return ReferenceCore(CONFIG)
    from sim.firmware_c import CCore

    return CCore(CONFIG)


def nominal() -> SensorInputs:
    s = SensorInputs(pose_valid=1, ground_quality=100, battery_v=12.3)
    s.accel_mps2[2] = 9.81
    return s


# --- the C program on the host ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def test_fw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if CC is None:
        pytest.skip("no C compiler (cc): the firmware core's C tests need one")
    """test_fw.c with AddressSanitizer and UBSan where the compiler has them (any out-of-bounds access or
    undefined behaviour on a fuzzed frame aborts it), else plain."""
    out = tmp_path_factory.mktemp("fw") / "test_fw"
    sources = [C_DIR / name for name in ("test_fw.c", "crawler_fw.c", "crawler_e2e.c", "crawler.c")]
    for sanitize in (["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g"], []):
        build = subprocess.run([CC, *CFLAGS, *sanitize, "-I", str(C_DIR), "-o", str(out), *map(str, sources),
                                "-lm"], capture_output=True, text=True, check=False)
        if build.returncode == 0:
            return out
    raise AssertionError(f"{CC} failed:\n{build.stderr}")


def test_vectors_are_what_the_python_reference_makes() -> None:
    vectors = (REPO / "firmware_protocol" / "fw_vectors.txt").read_text()
    assert load_tool("gen_fw_vectors").render() == vectors, "run tools/gen_fw_vectors.py"


def xorshift_fuzz(core: FirmwareCore, frames: int, seed: int = 1) -> str:
    """test_fw.c's run_fuzz() statement for statement: the same frames, counts and checksum line, and the
    setpoints checked against the codec (an independent decoder) after every frame."""
    x = seed or 1

    def rand() -> int:
        nonlocal x
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        return x

    def fnv(h: int, value: int) -> int:
        for i in range(4):
            h = ((h ^ ((value >> (8 * i)) & 0xFF)) * 16777619) & 0xFFFFFFFF
        return h

    sensors = nominal()
    sensors.battery_v, sensors.pose_valid, sensors.ground_quality = 12.0, 0, 0
    accepted = refused = ignored = failures = 0
    h = 2166136261
    now = 0
    last_counter: int | None = None
    for i in range(frames):
        kind = rand() % 4
        can_id = CMD_ID if kind < 2 else rand() % 0x800
        dlc = 6 if kind == 0 else rand() % 9
        data = bytearray(rand() & 0xFF for _ in range(dlc))
        if kind == 0:
            data[5] = crc8_sae_j1850(CMD_ID, data[:5])
        before = core.last_command()
        ret = core.on_frame(can_id, bytes(data), now)
        after = core.last_command()
        valid = False
        if can_id == CMD_ID:
            try:
                valid = decode(CMD_ID, data).counter != last_counter
            except FrameError:
                valid = False
            if valid:
                last_counter = data[4] >> 4
        if ((ret == 0) != valid and can_id == CMD_ID) or (after != before and not valid):
            failures += 1
        if ret < 0:
            refused += 1
        elif can_id == CMD_ID:
            accepted += 1
        else:
            ignored += 1
        h = fnv(h, ret & 0xFFFFFFFF)
        now += 100
        if i % 64 == 63:
            left, right, mode, state = core.tick(now, sensors)
            h = fnv(fnv(fnv(h, _bits(left)), _bits(right)), (mode << 8) | state)
    if core.rejected_commands() != refused % 65536:
        failures += 1
    return (f"fuzz: frames={frames} accepted={accepted} refused={refused} ignored={ignored} "
            f"checksum={h:08x} failures={failures}")


def _bits(x: float) -> int:
    import struct

    return struct.unpack("<I", struct.pack("<f", x))[0]


def test_c_core_passes_the_vectors_and_its_fuzz_run_on_the_host(test_fw: Path, firmware_core: str) -> None:
    """The C program and the chosen core in Python (the ctypes library or the reference) agree on the
    fuzz run: same counts, same checksum of every return code and output; no setpoint moved on a frame
    the codec does not decode as a fresh MotorCommand."""
    run = subprocess.run([str(test_fw), str(REPO / "firmware_protocol" / "fw_vectors.txt"), str(FUZZ_FRAMES),
                          "1"], capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    vectors, fuzz = run.stdout.strip().splitlines()[-2:]
    assert vectors.startswith("fw vectors: steps=") and vectors.endswith(" failures=0")
    assert fuzz == xorshift_fuzz(make_core(firmware_core), FUZZ_FRAMES)
    print(fuzz)


def test_the_vector_check_is_not_vacuous(test_fw: Path, tmp_path: Path) -> None:
    lines = (REPO / "firmware_protocol" / "fw_vectors.txt").read_text().splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith("D ") and not line.endswith(" 0 "))
    parts = lines[i].split()
    parts[-1] = parts[-1][:-2] + ("00" if not parts[-1].endswith("00") else "01")
    lines[i] = " ".join(parts)
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("\n".join(lines) + "\n")
    run = subprocess.run([str(test_fw), str(wrong)], capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 1 and f"line {i + 1}: a frame differs" in run.stdout


# --- both cores in process ----------------------------------------------------------------------------------

def _frames(core: FirmwareCore, now: int, sensors: SensorInputs) -> dict[int, bytes]:
    return dict(core.frames_due(now, sensors))


@pytest.mark.parametrize(("reading", "axis", "value", "frame", "bit"), [
    ("gyro_radps", 2, math.nan, ImuGyro, CrawlerFault.IMU),
    ("belt_left_mps", None, math.inf, TrackSpeeds, CrawlerFault.ODOMETRY),
    ("pose_theta_rad", None, -math.inf, OdomPose, CrawlerFault.LOCALISER),
    ("pose_x_m", None, 5000.0, OdomPose, CrawlerFault.LOCALISER),
])
def test_nan_or_infinite_readings_are_fault_bits_not_values(firmware_core: str, reading: str,
                                                            axis: int | None, value: float, frame: type,
                                                            bit: CrawlerFault) -> None:
    core = make_core(firmware_core)
    sensors = nominal()
    core.tick(0, sensors)
    core.frames_due(0, sensors)
    now = 100_000  # every message is due
    if axis is None:
        setattr(sensors, reading, value)
    else:
        getattr(sensors, reading)[axis] = value
    core.tick(now, sensors)
    sent = _frames(core, now, sensors)
    assert core.faults() & bit
    assert MESSAGE_IDS[frame] not in sent  # not sent as a value
    assert decode(*next((i, d) for i, d in sent.items() if i == 0x300)).message.faults & bit
    assert len(sent) == 6  # the other messages still go


def test_drive_clamps_keeping_the_ratio_and_ramps_at_the_limits(firmware_core: str) -> None:
    core = make_core(firmware_core)
    sensors = nominal()
    core.on_frame(*encode(MotorCommand(3.0, -1.5, Mode.DRIVE), 1), 60_000)
    cmd = core.last_command()
    assert (cmd.left, cmd.right) == (1.0, pytest.approx(-0.5, abs=1e-6))  # curvature kept
    outputs = [core.tick(60_000 + 2000 * k, sensors) for k in range(60)]  # 500 Hz for 120 ms
    lefts = [o[0] for o in outputs]
    assert max(b - a for a, b in itertools.pairwise(lefts)) <= 2.0 * 0.002 + 1e-6  # max accel
    assert outputs[-1][2:] == (Mode.DRIVE, 2)
    later = [core.tick(200_000 + 2000 * k, sensors) for k in range(400)]  # the timeout at 260 ms
    states = [o[3] for o in later]
    assert 3 in states and later[-1][:2] == (0.0, 0.0)  # CMD_TIMEOUT, ramped to zero at 2 m/s^2
    ramp = [o[0] for o in later if o[3] == 3]
    assert max(a - b for a, b in itertools.pairwise(ramp)) <= 2.0 * 0.002 + 1e-6  # the acceleration limit


def test_estop_and_motor_faults_win_over_a_drive_command(firmware_core: str) -> None:
    core = make_core(firmware_core)
    sensors = nominal()
    core.on_frame(*encode(MotorCommand(0.5, 0.5, Mode.DRIVE), 1), 60_000)
    assert core.tick(60_000, sensors)[3] == 2
    sensors.estop = 1
    assert core.tick(62_000, sensors)[2:] == (Mode.BRAKE, 4)
    sensors.estop, sensors.faults = 0, int(CrawlerFault.MOTOR_RIGHT)
    assert core.tick(64_000, sensors)[3] == 5
    drive = core.drive_target()
    assert drive.left_on and not drive.right_on


def test_the_simulator_runs_alike_on_either_core() -> None:
    """The same noisy run with faults, commands good and bad, COAST, BRAKE and a timeout: identical frames
    (bytes and times) and truth with the C core and with the Python reference."""
    from sim.firmware_c import FirmwareLibraryError, load

    try:
        load()
    except FirmwareLibraryError as exc:
        pytest.skip(f"C firmware core: {exc}")
    runs = []
    for core in ("c", "python"):
        sim = make_sim(firmware_core=core, noise=SensorNoise(), seed=5,
                       faults=[EStop(1.0, 1.3), MotorFault("left", 2.0, 2.2)])
        driver = Driver(sim)
        driver.drive(0.6, 0.9, 1.5, keep=True)
        bad = encode(MotorCommand(0.2, 0.2, Mode.DRIVE), 3)[1]
        sim.receive(can.Message(arbitration_id=CMD_ID, data=bad[:-1], is_extended_id=False))  # refused
        driver.drive(3.0, 1.0, 0.5, keep=True)
        driver.drive(0.5, 0.5, 0.3, Mode.COAST, keep=True)
        driver.drive(0.5, 0.5, 0.3, Mode.BRAKE, keep=True)
        driver.frames.extend(sim.run_until(sim.t + 0.5))  # timeout
        runs.append(([(f.timestamp, f.arbitration_id, bytes(f.data)) for f in driver.frames], sim.truth(),
                     sim.rejected_commands))
    assert runs[0] == runs[1]
    assert runs[0][2] == 1 and len(runs[0][0]) > 2000


def test_auto_falls_back_to_python_saying_why(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                              caplog: pytest.LogCaptureFixture) -> None:
    from sim import firmware_c

    monkeypatch.setenv(firmware_c.LIBRARY_ENV, str(tmp_path / "missing.so"))
    monkeypatch.delenv(choice.FIRMWARE_ENV, raising=False)
    firmware_c.load.cache_clear()
    choice._resolve.cache_clear()
    try:
        with caplog.at_level(logging.INFO, logger="sim.firmware_choice"):
            firmware = choice.open_firmware("auto", DEFAULT_VEHICLE, FirmwareParams())
        assert firmware.name == "python"
        assert "Python reference core" in caplog.text and "missing.so is not built" in caplog.text
        with pytest.raises(choice.SimConfigError, match=r"firmware c: .*missing\.so is not built"):
            choice.open_firmware("c", DEFAULT_VEHICLE, FirmwareParams())
    finally:
        firmware_c.load.cache_clear()
        choice._resolve.cache_clear()


def test_linux_socketcan_runner_compiles(tmp_path: Path) -> None:
    """crawler_fw_linux.c builds here (no SocketCAN in this kernel to run it)."""
    if CC is None:
        pytest.skip("no C compiler (cc)")
    out = tmp_path
    sources = [C_DIR / n for n in ("crawler_fw_linux.c", "crawler_fw.c", "crawler_e2e.c", "crawler.c")]
    build = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion", "-O2", "-I",
                            str(C_DIR), "-o", str(out / "crawler_fw_linux"), *map(str, sources), "-lm"],
                           capture_output=True, text=True, check=False)
    assert build.returncode == 0, build.stderr
