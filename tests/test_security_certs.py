"""deploy/make-certs.sh: the fleet's CA and certificates, checked with openssl itself."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "deploy" / "make-certs.sh"
OPENSSL = "/usr/bin/openssl"

pytestmark = pytest.mark.skipif(not Path(OPENSSL).is_file(),
                                reason="openssl is not installed at /usr/bin/openssl")


def x509(cert: Path, *options: str) -> str:
    return subprocess.run([OPENSSL, "x509", "-in", str(cert), "-noout", *options], capture_output=True,
                          text=True, check=True).stdout


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tls")
    done = subprocess.run(["bash", str(SCRIPT), "-H", "ground-station.local", "-H", "10.1.2.3", str(out),
                           "crawler1", "crawler2"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return out


def test_every_certificate_is_signed_by_the_fleet_ca_and_named_for_its_identity(fleet: Path) -> None:
    for name in ("router", "ground-station", "crawler1", "crawler2"):
        cert = fleet / name / "cert.pem"
        verify = subprocess.run([OPENSSL, "verify", "-CAfile", str(fleet / "ca.pem"), str(cert)],
                                capture_output=True, text=True)
        assert verify.returncode == 0, verify.stdout + verify.stderr
        common_name = "vtrack-router" if name == "router" else name
        assert f"CN = {common_name}" in x509(cert, "-subject")
    assert "CA:TRUE" in x509(fleet / "ca.pem", "-ext", "basicConstraints")


def test_only_the_router_may_serve_and_its_names_cover_the_given_hosts(fleet: Path) -> None:
    router = x509(fleet / "router" / "cert.pem", "-ext", "extendedKeyUsage,subjectAltName")
    assert "TLS Web Server Authentication" in router
    for name in ("DNS:localhost", "IP Address:127.0.0.1", "DNS:ground-station.local", "IP Address:10.1.2.3"):
        assert name in router
    for client in ("ground-station", "crawler1"):
        usage = x509(fleet / client / "cert.pem", "-ext", "extendedKeyUsage")
        assert "TLS Web Client Authentication" in usage
        assert "Server Authentication" not in usage


def test_private_keys_are_readable_by_their_owner_only(fleet: Path) -> None:
    keys = [fleet / "ca-key.pem", *(fleet / n / "key.pem" for n in ("router", "ground-station", "crawler1"))]
    for key in keys:
        assert key.stat().st_mode & 0o077 == 0, f"{key} is readable by others"


def test_a_second_run_keeps_the_ca_and_adds_a_vehicle(fleet: Path) -> None:
    ca_before = (fleet / "ca.pem").read_bytes()
    done = subprocess.run(["bash", str(SCRIPT), str(fleet), "crawler3"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert (fleet / "ca.pem").read_bytes() == ca_before
    for name in ("crawler1", "crawler3"):
        cert = fleet / name / "cert.pem"
        verify = subprocess.run([OPENSSL, "verify", "-CAfile", str(fleet / "ca.pem"), str(cert)],
                                capture_output=True, text=True)
        assert verify.returncode == 0, verify.stdout


@pytest.mark.parametrize(("args", "message"), [
    (["OUT"], "usage:"),
    (["OUT", "bad id"], "bad vehicle id 'bad id'"),
    (["OUT", "crawler/1"], "bad vehicle id"),
    (["OUT", "router"], "'router' is reserved"),
])
def test_bad_arguments_are_refused_with_a_reason(tmp_path: Path, args: list[str], message: str) -> None:
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    done = subprocess.run(["bash", str(SCRIPT), *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert message in done.stderr
    assert not (tmp_path / "out" / "ca.pem").exists()
