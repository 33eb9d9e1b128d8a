"""Zenoh TLS, mutual authentication and access control (issue 7): certificates made with openssl in a
temporary directory, publishers in separate processes (tests/payload/zenoh_tls_helper.py) over loopback.

"Not delivered" is decided by an order barrier, never a sleep: the rogue puts the forbidden sample
and then a marker on a key it may use, in one session at one priority; once the marker has arrived,
a delivered forbidden sample would have arrived before it.
"""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from payload import keys
from payload.adapters import zenoh_certs
from payload.adapters.zenoh_acl import swarm_access_control
from payload.adapters.zenoh_bus import Bus, TlsSettings, ZenohSettings, build_config
from payload.config import ZenohSection
from sitl.demo_procs import free_tcp_port as free_port

HELPER = Path(__file__).with_name("zenoh_tls_helper.py")
REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 20.0
SWARM = "tls"


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, zenoh_certs.Identity]:
    made = zenoh_certs.make_swarm(tmp_path_factory.mktemp("swarm"), 2, extra=("console",))
    foreign = zenoh_certs.make_swarm(tmp_path_factory.mktemp("foreign"), 1)
    made["foreign_uav1"] = foreign["uav1"]
    return made


def tls_of(ident: zenoh_certs.Identity) -> TlsSettings:
    return TlsSettings(str(ident.ca_file), str(ident.cert_file), str(ident.key_file))


class Publisher:
    """One helper process, read for its single status line, stopped by closing stdin / killed by PID."""

    def __init__(self, connect: str, ident: zenoh_certs.Identity | None, puts: list[tuple[str, str]],
                 *, ca: Path, mode: str = "peer", timeout_s: float = 10.0, acl: bool = False):
        args = ["--mode", mode, "--connect", connect, "--ca", str(ca), "--timeout", str(timeout_s)]
        if acl:
            args += ["--acl", SWARM]
        if ident is not None:
            args += ["--cert", str(ident.cert_file), "--key", str(ident.key_file), "--ca", str(ident.ca_file)]
        for key, text in puts:
            args += ["--put", f"{key}={text}"]
        self.stderr = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([sys.executable, str(HELPER), *args], cwd=REPO, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.stderr)

    def status(self, timeout_s: float = TIMEOUT_S) -> str:
        buf = b""
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while b"\n" not in buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    pytest.fail(f"helper silent for {timeout_s} s: {self.diagnostics()}")
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    pytest.fail(f"helper exited without a status: {self.diagnostics()}")
                buf += chunk
        return buf.split(b"\n", 1)[0].decode()

    def diagnostics(self) -> str:
        self.stderr.seek(0)
        return f"rc={self.proc.poll()} stderr={self.stderr.read()[-1500:]!r}"

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (subprocess.TimeoutExpired, BrokenPipeError):
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=TIMEOUT_S)
        self.proc.stdout.close()
        self.stderr.close()


@pytest.fixture
def listener(certs):
    """The test's own process: a TLS peer listening on a free loopback port, subscribed to the whole
    swarm: as ``console`` without access control, or as ``groundlink`` with the swarm's (from config)."""
    ca = certs["console"].ca_file
    opened: list[Bus] = []
    started: list[Publisher] = []

    def open_listener(acl: bool):
        endpoint = f"tls/127.0.0.1:{free_port()}"
        if acl:  # as the ground link builds it from its [zenoh] config: uav1..uav64, groundlink
            ground = certs["groundlink"]
            settings = ZenohSection(
                listen=(endpoint,), gossip_scouting=False, tls_enabled=True, tls_ca_file=str(ca),
                tls_cert_file=str(ground.cert_file), tls_key_file=str(ground.key_file),
            ).settings(SWARM)
            assert "access_control" in settings.extra
        else:
            settings = ZenohSettings(listen=(endpoint,), multicast_scouting=False, gossip_scouting=False,
                                     tls=tls_of(certs["console"]))
        bus = Bus(settings).open()
        opened.append(bus)
        rx = bus.subscribe(f"{keys.swarm_prefix(SWARM)}/**")

        def publisher(ident, puts, **kw) -> Publisher:
            p = Publisher(endpoint, ident, puts, ca=certs["console"].ca_file, **kw)
            started.append(p)
            return p

        return bus, rx, publisher

    try:
        yield open_listener
    finally:
        for p in started:
            p.stop()
        for b in opened:
            b.close()


def until_marker(rx, marker: str) -> list[tuple[str, str]]:
    """Every sample up to and including the one whose payload is ``marker`` (fails on timeout)."""
    got: list[tuple[str, str]] = []
    deadline = time.monotonic() + TIMEOUT_S
    while not got or got[-1][1] != marker:
        item = rx.get(max(0.0, deadline - time.monotonic()))
        assert item is not None, f"marker {marker!r} not received; got {got}"
        got.append((item.key, item.payload.decode()))
    return got


# ----------------------------------------------------------------------------- settings and files


def test_tls_settings_map_onto_zenoh_config(certs):
    tls = tls_of(certs["uav1"])
    cfg = build_config(ZenohSettings(listen=("tls/127.0.0.1:7447",), tls=tls))
    assert cfg.get_json("transport/link/tls/enable_mtls") == "true"
    assert cfg.get_json("transport/link/tls/listen_certificate") == f'"{certs["uav1"].cert_file}"'
    assert cfg.get_json("transport/link/tls/connect_private_key") == f'"{certs["uav1"].key_file}"'
    assert cfg.get_json("transport/link/tls/root_ca_certificate") == f'"{certs["uav1"].ca_file}"'
    assert not ZenohSettings(listen=("tls/127.0.0.1:7447",), tls=tls).is_plain
    assert ZenohSettings().is_plain


def test_tls_settings_refuse_missing_and_non_pem_files(certs, tmp_path):
    ident = certs["uav1"]
    with pytest.raises(ValueError, match=r"tls\.key_file=.*no such file"):
        TlsSettings(str(ident.ca_file), str(ident.cert_file), str(tmp_path / "absent.key"))
    with pytest.raises(ValueError, match=r"tls\.ca_file=.*no such file"):
        TlsSettings(str(tmp_path), str(ident.cert_file), str(ident.key_file))  # a directory
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate\n")
    with pytest.raises(ValueError, match=r"tls\.cert_file=.*not a PEM file"):
        TlsSettings(str(ident.ca_file), str(junk), str(ident.key_file))
    with pytest.raises(ValueError, match=r"tls\.mtls=.*true or false"):
        TlsSettings(str(ident.ca_file), str(ident.cert_file), str(ident.key_file), mtls="yes")


def test_tls_refuses_plain_endpoints(certs):
    with pytest.raises(ValueError, match=r"connect\[0\]='tcp/127.0.0.1:7447'.*tls/"):
        ZenohSettings(connect=("tcp/127.0.0.1:7447",), tls=tls_of(certs["uav1"]))


def test_cert_generator_cli_writes_a_verifiable_swarm(tmp_path):
    assert zenoh_certs.main(["--out", str(tmp_path), "--uavs", "3"]) == 0
    for name in ("uav1", "uav2", "uav3", "groundlink"):
        cert = tmp_path / f"{name}.pem"
        done = subprocess.run(["openssl", "verify", "-CAfile", str(tmp_path / "ca.pem"), str(cert)],
                              capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        subject = subprocess.run(["openssl", "x509", "-noout", "-subject", "-in", str(cert)],
                                 capture_output=True, text=True, check=True).stdout
        assert subject.strip().endswith(f"CN = {name}")
        assert (tmp_path / f"{name}.key").stat().st_mode & 0o077 == 0
    assert not (tmp_path / "uav4.pem").exists()
    with pytest.raises(ValueError, match="name='Bad'"):
        zenoh_certs.make_identity(tmp_path, "Bad", tmp_path / "ca.pem", tmp_path / "ca.key")


def test_access_control_table_per_uav_prefix():
    acl = swarm_access_control(SWARM, [2, 1])
    rules = {r["id"]: r for r in acl["rules"]}
    assert acl["default_permission"] == "deny"
    assert rules["uav1_put"]["key_exprs"] == ["groundwatch/tls/uav/1/**"]
    assert rules["uav2_put"]["key_exprs"] == ["groundwatch/tls/uav/2/**"]
    assert rules["uav2_put"]["flows"] == ["ingress"]  # the subject is the remote end in both flows
    assert rules["deliver"]["flows"] == ["egress"] and rules["deliver"]["key_exprs"] == ["groundwatch/tls/**"]
    assert rules["alerts"]["key_exprs"] == ["groundwatch/tls/alerts"]
    policies = {p["id"]: p for p in acl["policies"]}
    assert policies["groundlink_alerts"]["subjects"] == ["groundlink"]
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["uav2"] == ["uav2"]
    with pytest.raises(ValueError, match="uav_id"):
        swarm_access_control(SWARM, [0])


# ----------------------------------------------------------------------------- real sessions


def test_mtls_peer_with_valid_certificate_is_delivered(listener, certs):
    bus, rx, publisher = listener(acl=False)
    key = keys.tracks_key(SWARM, 1, "local")
    p = publisher(certs["uav1"], [(key, "hello")])
    assert p.status() == "SENT"
    assert until_marker(rx, "hello") == [(key, "hello")]


def test_certificate_of_another_ca_cannot_join(listener, certs):
    bus, rx, publisher = listener(acl=False)
    key = keys.tracks_key(SWARM, 1, "local")
    p = publisher(certs["foreign_uav1"], [(key, "spoof")], timeout_s=2.0)
    assert p.status() == f"NOMATCH {key}"
    assert p.proc.wait(timeout=TIMEOUT_S) == 3
    assert len(rx) == 0 and list(bus.session.info.peers_zid()) == []


def test_process_without_certificate_cannot_join(listener, certs):
    bus, rx, publisher = listener(acl=False)
    p = publisher(None, [(keys.alerts_key(SWARM), "spoof")], mode="client")
    status = p.status()
    assert status.startswith("OPENFAIL"), status
    assert len(rx) == 0 and list(bus.session.info.peers_zid()) == []


def test_acl_refuses_tracks_under_another_uavs_id(listener, certs):
    bus, rx, publisher = listener(acl=True)
    spoof, own = keys.tracks_key(SWARM, 1, "local"), keys.tracks_key(SWARM, 2, "local")
    rogue = publisher(certs["uav2"], [(spoof, "spoof"), (own, "marker2")])
    assert rogue.status() == "SENT"
    assert until_marker(rx, "marker2") == [(own, "marker2")]
    genuine = publisher(certs["uav1"], [(spoof, "genuine")], acl=True)  # its own egress rules too
    assert genuine.status() == "SENT"
    assert until_marker(rx, "genuine") == [(spoof, "genuine")]
    assert rx.drain() == []


def test_acl_refuses_alerts_not_from_the_groundlink(listener, certs):
    bus, rx, publisher = listener(acl=True)
    alerts, own = keys.alerts_key(SWARM), keys.tracks_key(SWARM, 2, "fused")
    rogue = publisher(certs["uav2"], [(alerts, "spoof"), (own, "marker2")])
    assert rogue.status() == "SENT"
    assert until_marker(rx, "marker2") == [(own, "marker2")]
    ground = publisher(certs["groundlink"], [(alerts, "alert")], acl=True)
    assert ground.status() == "SENT"
    assert until_marker(rx, "alert") == [(alerts, "alert")]
    assert rx.drain() == []


def test_payload_process_warns_loudly_on_plain_zenoh(tmp_path):
    import logging

    from payload.adapters.sd_notify import Notifier
    from payload.adapters.zenoh_bus import PLAIN_WARNING
    from payload.app import PayloadApp
    from payload.config import parse_config
    from tests.payload.test_app import FakeLink, Wall

    cfg = parse_config({
        "uav": {"id": 1, "swarm": SWARM},
        "mavlink": {"url": "udpin:127.0.0.1:14550"},
        "zenoh": {"listen": [], "connect": [], "gossip_scouting": False},
        "process": {"state_directory": str(tmp_path / "state")},
    })
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logger = logging.getLogger(f"test.zenoh_tls.{os.getpid()}")
    logger.addHandler(handler)
    link = FakeLink()
    app = PayloadApp(cfg, link_factory=lambda c, p, log: link, notifier=Notifier({}), wall=Wall(),
                     logger=logger)
    app._start()
    try:
        warnings = [r for r in records if r.levelname == "WARNING" and r.getMessage() == PLAIN_WARNING]
        assert len(warnings) == 1
        assert "no TLS" in PLAIN_WARNING
    finally:
        app._shutdown()


def test_config_zenoh_tls_fields(certs, tmp_path):
    from payload.config import ConfigError, parse_config

    ident = certs["uav1"]
    zen = {"listen": ["tls/127.0.0.1:7447"], "tls_enabled": True, "tls_ca_file": str(ident.ca_file),
           "tls_cert_file": str(ident.cert_file), "tls_key_file": str(ident.key_file)}
    base = {"uav": {"id": 1}, "mavlink": {"url": "udpin:127.0.0.1:14550"}}
    settings = parse_config({**base, "zenoh": zen}).zenoh.settings()
    assert settings.tls == tls_of(ident) and not settings.is_plain
    assert parse_config(base).zenoh.settings().is_plain
    with pytest.raises(ConfigError, match=r"^zenoh\.tls_key_file: .*no such file"):
        parse_config({**base, "zenoh": {**zen, "tls_key_file": str(tmp_path / "gone.key")}})
    with pytest.raises(ConfigError, match=r"zenoh\.listen\[0\].*tls/"):
        parse_config({**base, "zenoh": {**zen, "listen": ["tcp/127.0.0.1:7447"]}})
