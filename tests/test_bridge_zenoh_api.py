"""The vehicle's zenoh endpoints over real zenoh sessions on 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from bridge.zenoh_api import DEFAULT_LISTEN, ZenohApi, ZenohConfigError, default_config, load_config
from harness.testbench import free_tcp_port, zenoh_test_config

ROOT = Path(__file__).resolve().parents[1]



def peer_config(*, listen: int | None = None, connect: int | None = None, mode: str = "peer") -> zenoh.Config:
    return zenoh_test_config(mode, listen=[f"tcp/127.0.0.1:{listen}"] if listen else [],
                             connect=[f"tcp/127.0.0.1:{connect}"] if connect else [])


class Handler:
    """A stand-in for the control loop's request handling: answers from the calling worker thread."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, bytes, str]] = []

    def __call__(self, kind: str, payload: bytes) -> dict[str, Any]:
        self.calls.append((kind, payload, threading.current_thread().name))
        if kind == "trajectory":
            data = json.loads(payload)
            if "samples" in data:
                return {"accepted": True, "id": "0001-abcd", "duration": 12.5}
            return {"accepted": False, "error": "payload needs 'samples' or 'waypoints'"}
        if payload == b"boom":
            raise RuntimeError("handler bug")
        return {"accepted": True, "command": json.loads(payload)["command"]}


@pytest.fixture
def api_and_client() -> Iterator[tuple[ZenohApi, zenoh.Session, Handler]]:
    port = free_tcp_port()
    handler = Handler()
    api = ZenohApi("crawler1", handler, config_factory=lambda: peer_config(listen=port))
    assert api.start(), api.last_error
    client = zenoh.open(peer_config(connect=port))
    try:
        yield api, client, handler
    finally:
        client.close()
        api.close()


def _get(session: zenoh.Session, key: str, payload: str | None, timeout: float = 5.0) -> list[dict[str, Any]]:
    replies = session.get(key, payload=payload, timeout=timeout)
    return [json.loads(r.ok.payload.to_string()) for r in replies if r.ok is not None]


def _wait_replies(session: zenoh.Session, key: str, payload: str) -> list[dict[str, Any]]:
    """Queryables need a moment to be announced to a newly connected peer."""
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        replies = _get(session, key, payload, timeout=1.0)
        if replies:
            return replies
    return []


def test_trajectory_and_command_queries_are_answered_by_a_worker(api_and_client) -> None:
    _, client, handler = api_and_client
    accepted = _wait_replies(client, "vtrack/crawler1/trajectory", json.dumps({"samples": {}}))
    assert accepted == [{"accepted": True, "id": "0001-abcd", "duration": 12.5}]
    refused = _get(client, "vtrack/crawler1/trajectory", json.dumps({"speed": 1}))
    assert refused[0]["accepted"] is False and "samples" in refused[0]["error"]
    assert _get(client, "vtrack/crawler1/command", '{"command": "stop"}') == [
        {"accepted": True, "command": "stop"}
    ]
    # A failing handler is answered with an error, and the worker survives it.
    broken = _get(client, "vtrack/crawler1/command", "boom")
    assert broken[0]["accepted"] is False and "handler bug" in broken[0]["error"]
    assert _get(client, "vtrack/crawler1/command", '{"command": "reset"}')[0]["command"] == "reset"
    assert {name for _, _, name in handler.calls} == {"vtrack-zenoh-queries"}, "never in a zenoh thread"
    # Another vehicle's key space is not answered.
    assert _get(client, "vtrack/crawler2/command", '{"command": "stop"}', timeout=0.5) == []


def test_telemetry_status_and_liveliness(api_and_client) -> None:
    api, client, _ = api_and_client
    telemetry: queue.SimpleQueue[dict] = queue.SimpleQueue()
    status: queue.SimpleQueue[dict] = queue.SimpleQueue()
    for key, sink in (("telemetry", telemetry), ("status", status)):
        client.declare_subscriber(f"vtrack/crawler1/{key}",
                                  lambda s, sink=sink: sink.put(json.loads(s.payload.to_string())))
    alive = []
    end = time.monotonic() + 20.0
    while not alive and time.monotonic() < end:
        alive = [str(r.ok.key_expr) for r in client.liveliness().get("vtrack/*/alive", timeout=1.0) if r.ok]
    assert alive == ["vtrack/crawler1/alive"]
    # Publish until the subscriptions have propagated, then check what arrives.
    end = time.monotonic() + 20.0
    while telemetry.empty() and time.monotonic() < end:
        api.publish_telemetry({"t": 1.0, "state": "IDLE"})
        time.sleep(0.05)
    assert telemetry.get(timeout=1.0) == {"t": 1.0, "state": "IDLE"}
    api.publish_status({"t": 2.0, "state": "TRACKING", "previous": "IDLE", "reason": "upload"})
    assert status.get(timeout=5.0)["state"] == "TRACKING"
    assert _get(client, "vtrack/crawler1/status", None)[0]["state"] == "TRACKING", "a get answers the latest"


def test_liveliness_token_goes_away_with_the_service() -> None:
    port = free_tcp_port()
    api = ZenohApi("crawler3", Handler(), config_factory=lambda: peer_config(listen=port))
    assert api.start()
    client = zenoh.open(peer_config(connect=port))
    try:
        gone: queue.SimpleQueue[zenoh.SampleKind] = queue.SimpleQueue()
        liveliness = client.liveliness()
        liveliness.declare_subscriber("vtrack/crawler3/alive", lambda s: gone.put(s.kind), history=True)
        assert gone.get(timeout=5.0) == zenoh.SampleKind.PUT
        api.close()
        assert gone.get(timeout=5.0) == zenoh.SampleKind.DELETE
    finally:
        client.close()
        api.close()


def test_unreachable_router_does_not_block_and_is_retried() -> None:
    dead = free_tcp_port()
    api = ZenohApi("crawler1", Handler(), config_factory=lambda: peer_config(connect=dead, mode="client"),
                   retry_s=0.1)
    started = time.monotonic()
    try:
        assert api.start(wait_s=2.0) is False
        assert time.monotonic() - started < 2.0
        assert "Unable to connect" in (api.last_error or "")
        t0 = time.monotonic()
        for _ in range(1000):
            api.publish_telemetry({"t": 0.0})
        assert time.monotonic() - t0 < 0.5, "publishing while zenoh is down costs nothing"
    finally:
        api.close()


def test_default_config_matches_the_shipped_local_file() -> None:
    shipped = load_config(ROOT / "deploy" / "zenoh-bridge-local.json5")
    built = default_config()
    for key in ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled"):
        assert json.loads(shipped.get_json(key)) == json.loads(built.get_json(key)), key
    assert json.loads(built.get_json("listen/endpoints")) == [DEFAULT_LISTEN]
    assert DEFAULT_LISTEN.startswith("tcp/127.0.0.1:"), "loopback only"
    assert json.loads(built.get_json("scouting/multicast/enabled")) is False


def test_bad_zenoh_config_files_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ZenohConfigError, match="does not exist"):
        load_config(tmp_path / "missing.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ZenohConfigError, match="is invalid"):
        load_config(broken)
