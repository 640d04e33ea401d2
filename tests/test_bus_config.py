"""The bus configuration is checked before python-can opens it: unknown keys, bad CAN_CONFIG, nothing set.

The pure check (firmware_protocol/bus_config.py) against python-can's real interface classes, then both
shells that call it: the vehicle service's open_bus and `vtrack-sim` as a process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import uuid

import can
import pytest

from bridge.can_io import CanOpenError, open_bus
from bridge.config import default_config
from firmware_protocol.bus_config import BusConfigError, check_bus_config, interface_options
from harness.testbench import GROUP, ROOT, free_udp_port, udp_can_env

UDP = {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": GROUP}


@pytest.mark.parametrize(("given", "env"), [
    ({}, {**UDP, "CAN_CONFIG": '{"hop_limit": 0, "port": 43200}', "CAN_BITRATE": "500000"}),
    ({"interface": "virtual", "channel": "a"},
     {**UDP, "CAN_CONFIG": '{"interface": "socketcan", "fd": true}'}),
    ({"bitrate": 250000}, {"CAN_INTERFACE": "virtual", "CAN_CONFIG": '{"interface": "socketcan"}'}),
    ({"bustype": "virtual"}, {"CAN_CHANNEL": "b"}),
])
def test_the_merge_is_python_cans(monkeypatch: pytest.MonkeyPatch, given: dict[str, object],
                                  env: dict[str, str]) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    merged = check_bus_config(dict(given), env, {})
    cast = {k: can.util.cast_from_string(v) if isinstance(v, str) else v for k, v in merged.items()}
    python_can = can.util.load_config(path=os.devnull, config=dict(given))
    assert cast == {k: v for k, v in python_can.items() if v is not None}  # it adds channel: None


def test_a_typo_in_can_config_is_refused_naming_the_key_and_the_variable() -> None:
    env = {**UDP, "CAN_CONFIG": '{"hop_limit": 0, "prot": 43200}'}
    with pytest.raises(BusConfigError) as info:
        check_bus_config({}, env, {})
    text = str(info.value)
    assert text.startswith("CAN_CONFIG: unknown option 'prot' for the udp_multicast interface "
                           "(did you mean 'port'?); it accepts ")
    assert "hop_limit" in text and "port" in text


def test_a_typo_in_the_toml_options_is_refused_naming_its_section() -> None:
    with pytest.raises(BusConfigError, match=r"^\[can.options\]: unknown option 'recieve_own_messages' for "
                                             r"the virtual interface \(did you mean 'receive_own_messages'"):
        check_bus_config({"interface": "virtual", "recieve_own_messages": True}, {}, {},
                         given_source="[can.options]")


def test_a_typo_in_python_cans_config_file_is_named_too() -> None:
    with pytest.raises(BusConfigError, match=r"^python-can's config file .*: unknown option 'hoplimit'"):
        check_bus_config({}, {}, {"interface": "udp_multicast", "channel": GROUP, "hoplimit": "0"})


@pytest.mark.parametrize("text", ['{"port" 43200}', "{'port': 43200}", "port=43200"])
def test_bad_can_config_json_names_can_config(text: str) -> None:
    with pytest.raises(BusConfigError, match=r"^CAN_CONFIG is not valid JSON \(line 1, column \d+: "):
        check_bus_config({}, {**UDP, "CAN_CONFIG": text}, {})


def test_can_config_must_be_an_object() -> None:
    with pytest.raises(BusConfigError, match=r"^CAN_CONFIG must be a JSON object .* got list"):
        check_bus_config({}, {**UDP, "CAN_CONFIG": "[43200]"}, {})


def test_no_configuration_says_what_to_set_with_the_udp_example() -> None:
    with pytest.raises(BusConfigError) as info:
        check_bus_config({}, {"CAN_CONFIG": '{"port": 43200}'}, {}, settings_hint="[can] in the TOML")
    text = str(info.value)
    assert text.startswith("no CAN interface configured: set CAN_INTERFACE and CAN_CHANNEL")
    assert "[can] in the TOML" in text and "~/.canrc" in text
    assert "CAN_INTERFACE=udp_multicast CAN_CHANNEL=ff11:" in text and '"hop_limit": 0' in text


def test_an_unknown_interface_lists_python_cans() -> None:
    with pytest.raises(BusConfigError, match=r"^unknown CAN interface 'socketcann' \(from CAN_INTERFACE\); "
                                             r"python-can has: .*socketcan, "):
        check_bus_config({}, {"CAN_INTERFACE": "socketcann"}, {})


def test_precedence_is_python_cans_arguments_then_environment_then_file() -> None:
    merged = check_bus_config({"interface": "virtual"}, {"CAN_INTERFACE": "udp_multicast",
                                                         "CAN_CONFIG": '{"interface": "socketcan"}'},
                              {"interface": "socketcan", "receive_own_messages": "True"})
    assert merged["interface"] == "virtual"
    assert check_bus_config({}, {"CAN_INTERFACE": "virtual", "CAN_CONFIG": '{"interface": "socketcan"}'},
                            {})["interface"] == "virtual"  # CAN_INTERFACE overrides CAN_CONFIG's


def test_the_accepted_keys_include_what_an_interface_reads_from_its_kwargs() -> None:
    """kvaser's constructor reads most of its options with kwargs.get(): they are not refused."""
    options = interface_options("kvaser")
    assert options is not None and {"accept_virtual", "driver_mode", "single_handle"} <= options
    assert {"port", "hop_limit"} <= (interface_options("udp_multicast") or set())
    assert interface_options("socketcan") >= {"receive_own_messages", "local_loopback", "fd"}


def test_every_accepted_key_really_reaches_the_bus() -> None:
    """The check's answer for the virtual interface against python-can opening the bus with it."""
    channel = f"vtrack-cfg-{uuid.uuid4().hex}"
    given = {"interface": "virtual", "channel": channel, "receive_own_messages": True, "rx_queue_size": 10}
    check_bus_config(given, {}, {})
    with can.Bus(**given) as bus:
        bus.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
        assert bus.recv(1.0) is not None


def test_the_vehicle_service_refuses_a_typo_in_its_options(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(name, raising=False)
    config = dataclasses.replace(default_config().can, interface="udp_multicast", channel=GROUP,
                                 options={"hop_limit": 0, "prot": free_udp_port()})
    with pytest.raises(CanOpenError, match=r"^cannot open the CAN bus: \[can\] or \[can.options\] of the "
                                           r"service's configuration: unknown option 'prot'"):
        open_bus(config)


def test_the_vehicle_service_names_can_config(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": tru}')
    with pytest.raises(CanOpenError, match=r"^cannot open the CAN bus: CAN_CONFIG is not valid JSON"):
        open_bus(default_config().can)


def run_sim(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    return subprocess.run([sys.executable, "-m", "sim.cli", "--duration", "1"], cwd=ROOT,
                          env={**clean, "PYTHONPATH": str(ROOT), "HOME": str(ROOT / "nonexistent"), **env},
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("change", "says"), [
    ({"CAN_CONFIG": json.dumps({"hop_limit": 0, "prot": 43200})},
     "CAN_CONFIG: unknown option 'prot' for the udp_multicast interface (did you mean 'port'?)"),
    ({"CAN_CONFIG": '{"hop_limit": 0, "port": }'}, "CAN_CONFIG is not valid JSON (line 1, column"),
    ({"CAN_INTERFACE": "", "CAN_CHANNEL": "", "CAN_CONFIG": ""},
     "no CAN interface configured: set CAN_INTERFACE and CAN_CHANNEL"),
])
def test_the_simulator_refuses_a_bad_bus_configuration_in_one_line(change: dict[str, str], says: str) -> None:
    result = run_sim({**udp_can_env(free_udp_port()), **change})
    assert result.returncode == 3, result.stderr
    [line] = result.stderr.strip().splitlines()
    assert line.startswith(f"vtrack-sim: error: cannot open the CAN bus: {says}"), line
