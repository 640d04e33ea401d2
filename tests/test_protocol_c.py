"""The firmware's C code (generated from the DBC + crawler_e2e helpers) against the shared vectors."""

from __future__ import annotations

import dataclasses
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from firmware_protocol import codec, messages

REPO = Path(__file__).resolve().parent.parent
C_DIR = REPO / "firmware_protocol" / "c"
VECTORS = json.loads((REPO / "firmware_protocol" / "vectors.json").read_text())
DB = cantools.database.load_file(REPO / "firmware_protocol" / "crawler.dbc")
GCC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wpedantic", "-O2"]


def _values(message: str, values: dict[str, float], with_tolerance: bool) -> str:
    signals = {signal.name: signal for signal in DB.get_message_by_name(message).signals}
    tokens = []
    for name, value in values.items():
        token = f"{name}={value!r}"
        if with_tolerance:  # integers exact; scaled values within half a step, plus float noise
            scale = signals[name].scale
            token += "~0" if scale == 1 else f"~{abs(scale) / 2 + 1e-9 * max(1.0, abs(value))!r}"
        tokens.append(token)
    return " ".join(tokens)


def _vector_text() -> str:
    """vectors.json as the line format test_vectors.c reads (see its header)."""
    lines = ["# written by tests/test_protocol_c.py from firmware_protocol/vectors.json"]
    for frame in VECTORS["frames"]:
        counter = "-" if frame["counter"] is None else str(frame["counter"])
        lines.append(f"F {frame['message']} {counter} {frame['hex']} "
                     f"{_values(frame['message'], frame['values'], with_tolerance=True)}")
    for frame in VECTORS["invalid_frames"]:
        lines.append(f"I {frame['id']} {frame['hex'] or '-'} {frame['reason']}")
    for error in VECTORS["encode_errors"]:
        counter = "-" if error["counter"] is None else str(error["counter"])
        lines.append(f"E {error['message']} {counter} {error['signal']} "
                     f"{_values(error['message'], error['values'], with_tolerance=False)}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def vector_program(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if GCC is None:
        pytest.skip("gcc is not installed: the C vector test needs it")
    out = tmp_path_factory.mktemp("c") / "test_vectors"
    sources = [C_DIR / name for name in ("test_vectors.c", "crawler.c", "crawler_e2e.c")]
    build = subprocess.run([GCC, *CFLAGS, "-I", str(C_DIR), "-o", str(out), *map(str, sources), "-lm"],
                           capture_output=True, text=True, check=False)
    assert build.returncode == 0, f"gcc failed:\n{build.stderr}"
    return out


def test_c_code_passes_every_vector(vector_program: Path, tmp_path: Path) -> None:
    vectors = tmp_path / "vectors.txt"
    vectors.write_text(_vector_text())
    run = subprocess.run([str(vector_program), str(vectors)], capture_output=True, text=True, timeout=30,
                         check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = run.stdout.strip().splitlines()[-1]
    assert summary == (f"vectors: frames={len(VECTORS['frames'])} invalid={len(VECTORS['invalid_frames'])} "
                       f"encode_errors={len(VECTORS['encode_errors'])} builtin=6 failures=0")


def _random_frames(count: int, seed: int) -> list[str]:
    """F lines for random in-range values, encoded by the Python codec (ties avoided, see vectors.json)."""
    rng = random.Random(seed)
    lines = []
    while len(lines) < count:
        message = rng.choice(DB.messages)
        values: dict[str, float] = {}
        for signal in message.signals:
            if signal.name in ("Counter", "CRC"):
                continue
            if signal.choices:
                values[signal.name] = rng.choice(list(signal.choices))
            elif signal.scale == 1:
                values[signal.name] = rng.randint(int(signal.minimum), int(signal.maximum))
            else:
                values[signal.name] = rng.uniform(signal.minimum, signal.maximum)
        steps = [abs(value / message.get_signal_by_name(name).scale) for name, value in values.items()]
        if any(abs(step % 1.0 - 0.5) < 1e-6 for step in steps):
            continue
        cls = getattr(messages, message.name)
        by_signal = {"".join(part.capitalize() for part in field.name.split("_")): field.name
                     for field in dataclasses.fields(cls)}
        msg = cls(**{by_signal[name]: value for name, value in values.items()})
        counter = rng.randint(0, 15) if "Counter" in {s.name for s in message.signals} else None
        _, payload = codec.encode(msg, counter or 0)
        lines.append(f"F {message.name} {'-' if counter is None else counter} {payload.hex()} "
                     f"{_values(message.name, values, with_tolerance=True)}")
    return lines


def test_c_and_python_agree_on_random_values(vector_program: Path, tmp_path: Path) -> None:
    vectors = tmp_path / "random.txt"
    vectors.write_text("\n".join(_random_frames(300, seed=20240611)) + "\n")
    run = subprocess.run([str(vector_program), str(vectors)], capture_output=True, text=True, timeout=30,
                         check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "frames=300 " in run.stdout


def test_c_program_detects_a_wrong_vector(vector_program: Path, tmp_path: Path) -> None:
    """The C check is not vacuous: one flipped byte in a valid frame must fail it."""
    frame = VECTORS["frames"][0]
    wrong = bytearray.fromhex(frame["hex"])
    wrong[0] ^= 0x01
    vectors = tmp_path / "wrong.txt"
    vectors.write_text(f"F {frame['message']} {frame['counter']} {wrong.hex()} "
                       f"{_values(frame['message'], frame['values'], with_tolerance=True)}\n")
    run = subprocess.run([str(vector_program), str(vectors)], capture_output=True, text=True, timeout=30,
                         check=False)
    assert run.returncode == 1
    assert "packing the physical values does not give the vector's bytes" in run.stdout


def test_generated_c_matches_the_dbc() -> None:
    """crawler.h/.c are what tools/gen_c.py (cantools generate_c_source --use-round) makes of the DBC."""
    run = subprocess.run([sys.executable, str(REPO / "tools" / "gen_c.py"), "--check"],
                         capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stdout + run.stderr
