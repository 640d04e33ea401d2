"""`vtrack-bridge` on the command line: help, the default configuration, one-line errors and exit codes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bridge.cli import EXIT_BUS, EXIT_USAGE, main
from bridge.config import default_text

ROOT = Path(__file__).resolve().parents[1]


def test_help_lists_the_options() -> None:
    done = subprocess.run([sys.executable, "-m", "bridge", "--help"], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert done.returncode == 0
    for option in ("--config", "--print-default-config", "--vehicle-id", "--zenoh-config", "--log-dir",
                   "--can-log", "--rate"):
        assert option in done.stdout


def test_print_default_config_prints_the_documented_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-default-config"]) == 0
    out = capsys.readouterr().out
    assert out == default_text() == (ROOT / "bridge" / "default.toml").read_text()


@pytest.mark.parametrize(
    ("args", "text", "needle"),
    [
        (["--config", "{dir}/missing.toml"], None, "cannot read configuration file"),
        (["--config", "{dir}/bad.toml"], "[bridge]\nrate_hz = 0.0\n", "rate_hz must be finite and > 0"),
        (["--rate", "-3"], None, "bridge.rate_hz must be finite and > 0"),
        (["--vehicle-id", "a b"], None, "vehicle_id must be a non-empty zenoh key chunk"),
        (["--zenoh-config", "{dir}/missing.json5"], None, "does not exist"),
        (["--can-log", "{dir}/traffic.pcap"], None, "unknown format '.pcap'"),
    ],
)
def test_bad_options_are_one_line_errors_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], text: str | None, needle: str
) -> None:
    if text is not None:
        (tmp_path / "bad.toml").write_text(text)
    code = main([a.format(dir=tmp_path) for a in args])
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert err.startswith("vtrack-bridge: error: ") and needle in err and err.count("\n") == 1


def test_unavailable_bus_is_exit_code_3(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nosuchinterface")
    code = main(["--log-level", "ERROR"])
    err = capsys.readouterr().err
    assert code == EXIT_BUS
    assert err.startswith("vtrack-bridge: error: cannot open the CAN bus")
