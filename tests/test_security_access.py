"""The deployment's zenoh security, end to end over real TLS sessions on 127.0.0.1.

deploy/zenoh-router.json5 (the ground station's router, run by `vtrack router`), deploy/zenoh-ground.json5
(the `vtrack` commands) and deploy/zenoh-vehicle.json5 (a vehicle's bridge) are used as shipped, only
their /etc/vtrack paths, ports and passwords replaced; the certificates come from deploy/make-certs.sh.
The vehicle is the bridge's real zenoh interface (bridge.zenoh_api.ZenohApi) with a handler that
records what reached it.
"""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from bridge.zenoh_api import ZenohApi
from harness.testbench import free_tcp_port
from station.main import main

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
PASSWORDS = {"ground-station": "gs-Secret-1", "crawler1": "c1-Secret-2", "crawler2": "c2-Secret-3"}
TRAJECTORY = "t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,0,0,0.2,0\n1.0,0.2,0,0,0.2,0\n"



def _replace(text: str, old: str, new: str) -> str:
    assert old in text, f"the deployment file no longer has {old!r}"
    return text.replace(old, new)


def deploy_config(
    tmp: Path, name: str, port: int, *, tls: Path, identity: str | None = None, password: str | None = None
) -> Path:
    """A deploy/zenoh-<name>.json5 with its paths under `tmp`, the given port and credentials."""
    text = (DEPLOY / f"zenoh-{name}.json5").read_text()
    text = text.replace("/etc/vtrack/tls/", f"{tls}/").replace("/etc/vtrack/", f"{tmp}/")
    if name == "router":
        text = _replace(text, "tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    elif name == "ground":
        text = _replace(text, "tls/localhost:7447", f"tls/localhost:{port}")
    else:
        text = _replace(text, "tls/ground-station.local:7447", f"tls/localhost:{port}")
        text = _replace(text, f"{tls}/vehicle/", f"{tls}/{identity}/")
        text = _replace(text, 'user: "crawler1"', f"user: {json.dumps(identity)}")
    if password is not None:
        text = _replace(text, 'password: "change-me"', f"password: {json.dumps(password)}")
    path = tmp / f"{name}-{identity or 'ground'}-{password or 'none'}-{tls.name}.json5"
    path.write_text(text)
    return path


@dataclass
class Network:
    tmp: Path
    port: int
    tls: Path
    untrusted: Path
    calls: list[tuple[str, bytes]] = field(default_factory=list)

    def ground(self, password: str = PASSWORDS["ground-station"], tls: Path | None = None) -> Path:
        return deploy_config(self.tmp, "ground", self.port, tls=tls or self.tls, password=password)

    def vehicle(self, identity: str, password: str | None = None) -> Path:
        return deploy_config(
            self.tmp,
            "vehicle",
            self.port,
            tls=self.tls,
            identity=identity,
            password=password or PASSWORDS[identity],
        )


def _make_certs(out: Path, *vehicles: str) -> None:
    subprocess.run(
        ["bash", str(DEPLOY / "make-certs.sh"), str(out), *vehicles],
        check=True,
        capture_output=True,
        timeout=60,
    )


@pytest.fixture(scope="module")
def network(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Network]:
    tmp = tmp_path_factory.mktemp("security")
    net = Network(tmp, free_tcp_port(), tmp / "tls", tmp / "untrusted")
    _make_certs(net.tls, "crawler1", "crawler2")
    _make_certs(net.untrusted, "crawler1")
    (tmp / "zenoh-users.txt").write_text("".join(f"{user}:{pw}\n" for user, pw in PASSWORDS.items()))
    router_config = deploy_config(tmp, "router", net.port, tls=net.tls)
    router = subprocess.Popen(
        [sys.executable, "-m", "station.main", "router", "--zenoh-config", str(router_config)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert router.stdout is not None and "listening on tls/127.0.0.1" in router.stdout.readline(), (
        router.stderr.read() if router.stderr else ""
    )

    def handler(kind: str, payload: bytes) -> dict[str, Any]:
        net.calls.append((kind, payload))
        if kind == "trajectory":
            return {"accepted": True, "id": "0001-test", "duration": 1.0}
        return {"accepted": True, "command": json.loads(payload)["command"], "state": "STOPPED"}

    vehicle_config = net.vehicle("crawler1")
    api = ZenohApi("crawler1", handler, config_factory=lambda: zenoh.Config.from_file(str(vehicle_config)))
    stop = threading.Event()

    def publish() -> None:
        while not stop.wait(0.05):
            api.publish_telemetry({"t": 1.0, "state": "IDLE", "trajectory_id": None, "progress": 0.0})

    publisher = threading.Thread(target=publish, daemon=True)
    try:
        assert api.start(wait_s=10.0), f"the vehicle could not join the router: {api.last_error}"
        api.publish_status(
            {"t": 0.0, "state": "IDLE", "previous": "IDLE", "reason": "started", "trajectory_id": None}
        )
        publisher.start()
        yield net
    finally:
        stop.set()
        if publisher.is_alive():
            publisher.join()
        api.close()
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=20) == 0


def cli(*argv: str) -> int:
    return main([*argv, "--timeout", "2"])


def test_the_ground_station_may_upload_and_stop(
    network: Network, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "line.csv"
    path.write_text(TRAJECTORY)
    before = len(network.calls)
    assert cli("upload", str(path), "--zenoh-config", str(network.ground())) == 0
    assert cli("stop", "--zenoh-config", str(network.ground())) == 0
    assert [kind for kind, _ in network.calls[before:]] == ["trajectory", "command"]
    out = capsys.readouterr().out
    assert "accepted by crawler1: trajectory 0001-test" in out
    assert "crawler1: stop accepted" in out


def test_another_authenticated_identity_cannot_upload_or_stop_but_may_watch(
    network: Network, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "line.csv"
    path.write_text(TRAJECTORY)
    other = str(network.vehicle("crawler2"))  # a valid certificate and password, not the ground station's
    before = len(network.calls)
    assert cli("upload", str(path), "--zenoh-config", other) == 3
    assert cli("estop", "--zenoh-config", other) == 3
    assert network.calls[before:] == [], "a query from another identity reached the vehicle"
    err = capsys.readouterr().err
    assert "vehicle crawler1 is live but nothing came from vtrack/crawler1/trajectory" in err
    assert "vehicle crawler1 is live but nothing came from vtrack/crawler1/command" in err
    # ...while telemetry and status stay readable by every authenticated client
    assert cli("watch", "--once", "--zenoh-config", other) == 0
    assert cli("status", "--zenoh-config", other) == 0
    out = capsys.readouterr().out
    assert "crawler1  IDLE" in out
    assert "crawler1: IDLE (started)" in out


def test_a_client_without_credentials_is_refused_at_connection(
    network: Network, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ground = network.ground().read_text()
    no_certificate = tmp_path / "no-cert.json5"
    text = _replace(ground, "enable_mtls: true", "enable_mtls: false")
    for key in ("connect_private_key:", "connect_certificate:"):
        text = _replace(text, key, f"// {key}")
    no_certificate.write_text(text)
    no_password = tmp_path / "no-password.json5"
    text = _replace(ground, 'user: "ground-station"', "user: null")
    no_password.write_text(_replace(text, f'password: "{PASSWORDS["ground-station"]}"', "password: null"))
    plain_tcp = tmp_path / "tcp.json5"
    text = _replace(ground, f"tls/localhost:{network.port}", f"tcp/127.0.0.1:{network.port}")
    plain_tcp.write_text(_replace(text, 'protocols: ["tls"]', 'protocols: ["tcp"]'))
    before = len(network.calls)
    for config in (no_certificate, no_password, plain_tcp):
        assert cli("stop", "--zenoh-config", str(config)) == 3
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "cannot reach the zenoh router or vehicle" in err, err
    assert network.calls[before:] == []


def test_a_wrong_password_is_refused_at_connection(network: Network) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_file(str(network.ground(password="not-the-password"))))
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_file(str(network.vehicle("crawler2", password=PASSWORDS["crawler1"]))))


def test_an_untrusted_certificate_is_refused_at_connection(network: Network) -> None:
    # Same name and password as the ground station, but signed by another CA: refused by the router...
    untrusted = network.ground(tls=network.untrusted).read_text()
    mixed = network.tmp / "untrusted-identity.json5"
    mixed.write_text(_replace(untrusted, f"{network.untrusted}/ca.pem", f"{network.tls}/ca.pem"))
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_file(str(mixed)))
    # ...and a client that trusts only another CA refuses the router's certificate.
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_file(str(network.ground(tls=network.untrusted))))
    # The same client with the fleet's own credentials connects (the refusals above were the certificates).
    zenoh.open(zenoh.Config.from_file(str(network.ground()))).close()


def test_a_vehicle_cannot_pose_as_another(network: Network) -> None:
    impostor = zenoh.open(zenoh.Config.from_file(str(network.vehicle("crawler2"))))
    ground = zenoh.open(zenoh.Config.from_file(str(network.ground())))
    try:
        seen: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        ground.declare_subscriber("vtrack/crawler1/telemetry", lambda s: seen.put(s.payload.to_bytes()))
        impostor.declare_queryable(
            "vtrack/crawler3/command", lambda q: q.reply(q.key_expr, b'{"accepted":true}')
        )
        impostor.liveliness().declare_token("vtrack/crawler3/alive")
        for _ in range(20):
            impostor.put("vtrack/crawler1/telemetry", b'{"state":"FORGED"}')
        assert list(ground.get("vtrack/crawler3/command", payload=b'{"command":"stop"}', timeout=1.0)) == []
        assert [
            str(r.ok.key_expr)
            for r in ground.liveliness().get("vtrack/*/alive", timeout=1.0)
            if r.ok is not None
        ] == ["vtrack/crawler1/alive"]
        genuine = [seen.get(timeout=2.0) for _ in range(10)]  # the real vehicle's telemetry still flows
        assert all(b"FORGED" not in sample for sample in genuine)
    finally:
        impostor.close()
        ground.close()
