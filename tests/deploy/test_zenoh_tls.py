"""TLS for Zenoh with the committed configs (deploy/zenoh/router-tls.json5, session-tls.json5) and
the pinned Zenoh: with certificates from a throwaway CA (openssl), a client and a peer reach each
other through ``skyring router``, two peers link directly over TLS, and sessions without TLS or
without a certificate are refused (mutual TLS)."""

from __future__ import annotations

import queue
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from protocol.zenoh_config import build_config, free_loopback_port, has_match
from tests.waiting import wait_until

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed"),
]
DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def tls_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA, and router and host certificates it signed, valid for localhost and 127.0.0.1."""
    d = tmp_path_factory.mktemp("tls")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem",
             "-days", "2", "-subj", "/CN=skyring-test-ca", cwd=d)  # fmt: skip
    (d / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("router", "host"):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
                 "-subj", f"/CN={name}", cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", "san.ext", cwd=d)  # fmt: skip
    return d


def _localised(name: str, mount: str, tls_dir: Path) -> Path:
    """The committed config with its certificate directory (a container path) pointed at ``tls_dir``."""
    text = (DEPLOY / name).read_text()
    assert mount in text
    out = tls_dir / name
    out.write_text(text.replace(mount, f"{tls_dir}/"))
    return out


@pytest.fixture
def router(tls_dir: Path) -> Iterator[str]:
    config = _localised("router-tls.json5", "/etc/zenoh/tls/", tls_dir)
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "skyring.cli", "router", "--config", str(config), "--listen", endpoint],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    first = proc.stderr.readline()
    assert " listening on tls/" in first and "warning" not in first, first
    yield endpoint.replace("127.0.0.1", "localhost")  # the name its certificate gives
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0


def test_sessions_with_certificates_reach_each_other_and_peers_link_directly(
    tls_dir: Path, router: str, sessions: list[zenoh.Session]
) -> None:
    config = _localised("session-tls.json5", "/etc/skyring/tls/", tls_dir)
    station = zenoh.open(build_config(mode="client", connect=[router], config_file=config))
    sessions.append(station)
    agents = [
        zenoh.open(build_config(mode="peer", connect=[router], listen=["tls/127.0.0.1:0"], config_file=config))
        for _ in range(2)
    ]
    sessions.extend(agents)
    got: queue.Queue[bytes] = queue.Queue()
    station.declare_subscriber("skyring/uav/uav-1/state", lambda s: got.put(s.payload.to_bytes()))
    pub = agents[0].declare_publisher("skyring/uav/uav-1/state")
    assert wait_until(lambda: has_match(pub), 10)
    pub.put(b"over tls")
    assert got.get(timeout=5) == b"over tls"
    other = str(agents[1].info.zid())
    assert wait_until(lambda: other in {str(z) for z in agents[0].info.peers_zid()}, 10), "no direct TLS peer link"


def test_sessions_without_tls_or_without_a_certificate_are_refused(tls_dir: Path, router: str) -> None:
    port = router.rsplit(":", 1)[1]
    plain = build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    anonymous = build_config(mode="client", connect=[router])
    anonymous.insert_json5("transport/link/tls/root_ca_certificate", f'"{tls_dir / "ca.pem"}"')  # trusts, no cert
    for config in (plain, anonymous):
        started = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(config)
        assert time.monotonic() - started < 30
