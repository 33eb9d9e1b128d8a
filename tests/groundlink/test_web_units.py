"""The operator view's parts without a browser: the [web]/[foxglove] security rules, password hashes and
sessions, the picture and its update size, the sensor footprint, the record's acknowledgements and UAV
poses, and the console taking an acknowledgement from the ground link."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pymap3d
import pytest

from groundlink.alerts import AssembledText, RaisedBehaviour, ack_text, parse_ack_text
from groundlink.config import ConfigError, parse_config
from groundlink.console import ConsoleState, format_plain
from groundlink.record import Record
from groundlink.web.auth import Sessions, hash_password, parse_hash, verify_password
from groundlink.web.footprint import footprint_enu
from groundlink.web.picture import Picture
from groundlink.web.view import label_to_track_id
from groundlink.web.words import evidence_words
from payload.maths.frames import NED_TO_ENU
from tests.integration.procs import VENV_BIN

ORIGIN = (51.35, -2.0, 120.0)


def _cfg(web=None, foxglove=None):
    data = {"record": {"path": "/tmp/unused.db"}, "mavlink": {"gcs_urls": ["udpout:127.0.0.1:14550"]}}
    if web is not None:
        data["web"] = web
    if foxglove is not None:
        data["foxglove"] = foxglove
    return parse_config(data)


@pytest.fixture(scope="module")
def pem(tmp_path_factory):
    from tests.integration.web_rig import self_signed

    return self_signed(tmp_path_factory.mktemp("pem"))


USER = {"name": "cmdr", "password_hash": hash_password("pw", salt=b"0123456789abcdef")}


def test_the_view_is_off_and_on_the_loopback_by_default():
    c = _cfg()
    assert not c.web.enabled and c.web.bind == "127.0.0.1" and not c.foxglove.enabled
    assert c.foxglove.bind == "127.0.0.1"


@pytest.mark.parametrize("bind", ["0.0.0.0", "10.1.2.3", "::"])
def test_beyond_the_loopback_without_tls_is_refused(bind, pem):
    with pytest.raises(ConfigError, match=r"web\.bind.*needs TLS"):
        _cfg({"enabled": True, "bind": bind, "users": [USER]})
    with pytest.raises(ConfigError, match=r"web\.bind.*needs a login"):
        _cfg({"enabled": True, "bind": bind, "tls_cert_file": str(pem[0]), "tls_key_file": str(pem[1])})
    ok = _cfg({"enabled": True, "bind": bind, "tls_cert_file": str(pem[0]), "tls_key_file": str(pem[1]),
               "users": [USER]})
    assert ok.web.tls and ok.web.login_required
    with pytest.raises(ConfigError, match=r"foxglove\.bind.*needs TLS"):
        _cfg(foxglove={"enabled": True, "bind": bind})
    assert _cfg(foxglove={"enabled": True, "bind": bind, "tls_cert_file": str(pem[0]),
                          "tls_key_file": str(pem[1])}).foxglove.enabled


def test_bad_security_fields_are_refused_with_the_field(tmp_path, pem):
    not_pem = tmp_path / "x.pem"
    not_pem.write_text("hello")
    cases = [
        ({"enabled": True, "tls_cert_file": str(not_pem), "tls_key_file": str(pem[1])}, "web.tls_cert_file"),
        ({"enabled": True, "tls_cert_file": str(pem[0])}, "web.tls_key_file"),
        ({"users": [{"name": "a", "password_hash": "plain"}]}, r"web.users\[0\].password_hash"),
        ({"users": [USER, USER]}, r"web.users\[1\].name"),
        ({"users": [{"name": "a b", "password_hash": USER["password_hash"]}]}, r"web.users\[0\].name"),
        ({"bind": "example.com"}, "web.bind"),
        ({"tile_url": "https://tiles.example/z.png"}, "web.tile_url"),
    ]
    for web, field in cases:
        with pytest.raises(ConfigError, match=field):
            _cfg(web)
    with pytest.raises(ConfigError) as err:  # the hash itself is never echoed
        _cfg({"users": [{"name": "a", "password_hash": "secret-looking"}]})
    assert "secret-looking" not in str(err.value)


def test_run_check_refuses_an_open_view_at_start(tmp_path):
    cfg = tmp_path / "gl.toml"
    cfg.write_text('[record]\npath = "r.db"\n[mavlink]\ngcs_urls = ["udpout:127.0.0.1:14550"]\n'
                   '[web]\nenabled = true\nbind = "0.0.0.0"\n')
    r = subprocess.run([str(VENV_BIN / "groundwatch-groundlink"), "run", "--config", str(cfg), "--check"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "web.bind: '0.0.0.0': serving beyond the loopback needs TLS" in r.stderr


def test_password_hashes_and_sessions():
    h = hash_password("correct horse")
    assert h.startswith("scrypt$16384$8$1$") and parse_hash(h)[0] == 2**14
    assert verify_password("correct horse", h) and not verify_password("correct hors", h)
    assert hash_password("x") != hash_password("x")  # salted
    now = [0.0]
    s = Sessions(60.0, clock=lambda: now[0])
    tok = s.open("cmdr")
    assert s.user_of(tok) == "cmdr" and s.user_of("nope") is None and s.user_of(None) is None
    now[0] = 59.0
    assert s.user_of(tok) == "cmdr"  # used: pushed on
    now[0] = 118.0
    assert s.user_of(tok) == "cmdr"
    now[0] = 179.0
    assert s.user_of(tok) is None  # idle past the timeout
    tok2 = s.open("cmdr")
    s.close(tok2)
    assert s.user_of(tok2) is None


def test_picture_positions_trails_modes_levels_and_closing():
    p = Picture(ORIGIN, trail_s=2.0)
    events = []
    p.add_listener(lambda kind, payload: events.append(kind))
    for k in range(8):
        p.on_tracks(0.5 * k, [2**56 + 1, 7], np.array([[10.0 * k, 0.0], [0.0, -5.0 * k]]))
    p.on_modes(7, np.array([3.0, 3.5]), np.array([2, 7]))
    p.on_alert(1, 7, 3.5, "suspicious", "4742-like", 51.0, -2.0, "GW SUSPICIOUS ...", {"approx[4742]": 0.25})
    u = p.update()
    rows = {r[0]: r for r in u["tracks"]}
    lat, lon, _ = pymap3d.enu2geodetic(70.0, 0.0, 0.0, *ORIGIN)
    assert rows["1.0.1"][1:3] == [round(float(lat), 6), round(float(lon), 6)]
    assert rows["7"][3:] == [7, 1] and rows["1.0.1"][3:] == [-1, 0]
    snap = p.snapshot()
    assert len(snap["trails"]["7"]) == 5  # t 1.5 .. 3.5 s: the last trail_s
    assert snap["alerts"][0]["evidence"] == "approx[4742] 0.25" and snap["alerts"][0]["track"] == "7"
    t, m = p.mode_changes(7)
    assert t.tolist() == [3.0, 3.5] and m.tolist() == [2, 7]
    p.on_closed([7])
    assert [r[0] for r in p.update()["tracks"]] == ["1.0.1"] and p.track_id_of("7") is None
    assert events.count("alert") == 1 and "picture" in events


def test_an_update_is_a_few_kb_per_hundred_tracks():
    p = Picture(ORIGIN)
    rng = np.random.default_rng(1)
    ids = [(3 << 56) | (123456 << 32) | i for i in range(1000)]
    p.on_tracks(100.0, ids, rng.uniform(-3000, 3000, (1000, 2)))
    size = len(json.dumps(p.update(), separators=(",", ":")))
    assert size / 10 < 5000, size


def test_footprint_straight_down_and_towards_the_horizon():
    h = 400.0
    down = NED_TO_ENU @ np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], dtype=float)  # boresight down, x_s -> d
    fp = footprint_enu(np.array([10.0, 20.0, h]), down, (30.0, 20.0), 5000.0)
    assert np.allclose(fp.mean(axis=0), [10.0, 20.0], atol=1e-6)
    spans = sorted(np.ptp(fp, axis=0))
    # across: h tan(az) at every elevation; along: h tan(el) / cos(az), widest at the corners
    ha, va = math.radians(15), math.radians(10)
    want = sorted([2 * h * math.tan(ha), 2 * h * math.tan(va) / math.cos(ha)])
    assert spans == pytest.approx(want, rel=1e-6)
    level_north = NED_TO_ENU @ np.eye(3)  # boresight level, towards North: the far edge at the range limit
    fp = footprint_enu(np.array([0.0, 0.0, h]), level_north, (30.0, 20.0), 2000.0)
    assert np.hypot(fp[:, 0], fp[:, 1]).max() == pytest.approx(math.sqrt(2000.0**2 - h**2), rel=1e-6)
    assert fp[:, 1].min() > 0  # all ahead of the UAV


def test_labels_map_back_to_track_ids():
    for tid in (5, 2**32 - 1, (1 << 56) | (3 << 32) | 42, 2**64 - 1):
        from groundlink.alerts import track_label

        assert label_to_track_id(track_label(tid)) == tid
    assert label_to_track_id("1.x.2") is None and label_to_track_id("0.0.5") is None


def test_evidence_in_words():
    got = evidence_words({"weave_z": 3.14, "count[27|72]": 2})
    assert got == "weave 3.1 std above the noise; count[27|72] 2"
    assert evidence_words({"u_turn_deg": 171.2}) == "turned back through 171 deg"
    assert evidence_words({}) == ""


def _alert(rec, tid=9, behaviour="weaving"):
    raised = RaisedBehaviour(tid, 5.0, behaviour, "worrying", 1.0, 2.0, 51.35, -2.0, {})
    return rec.write_alert(raised, rec.write_behaviour(raised, True))


def test_record_acknowledgements_are_attributed_and_the_first_stands(tmp_path):
    with Record(tmp_path / "r.db") as rec:
        a = _alert(rec)
        row = rec.acknowledge(a.seq, "alice", "web-nologin", "127.0.0.1")
        assert (row.seq, row.who, row.via, row.peer) == (a.seq, "alice", "web-nologin", "127.0.0.1")
        again = rec.acknowledge(a.seq, "bob", "web", "127.0.0.1")
        assert again == row
        with pytest.raises(KeyError):
            rec.acknowledge(a.seq + 10, "alice", "web")
        with pytest.raises(ValueError, match="attributed"):
            rec.acknowledge(a.seq, " ", "web")
        rec.add_uav_pose(2, 7.0, 51.36, -2.01, 500.0, (1.0, 2.0, 380.0), None,
                         {"q": [1, 0, 0, 0], "flags": 44})
    with Record(tmp_path / "r.db", readonly=True) as rec:
        assert rec.acks()[a.seq].who == "alice"
        (p,) = rec.uav_poses()
        assert (p["uav_id"], p["t_s"], p["z_m"], p["gimbal"]["flags"]) == (2, 7.0, 380.0, 44)


def test_the_console_marks_an_alert_acknowledged_from_the_ground_link():
    st = ConsoleState()
    for i, trk in enumerate(("1.3.42", "1.3.43")):
        text = f"GW WORRYING trk {trk} weaving 51.35012,-1.99871"
        st.add_text(AssembledText(250, 191, 2, text, i, 1, True), 1.0)
    text = ack_text(7, (1 << 56) | (3 << 32) | 42, "weaving", "cmdr")
    assert text == "GW ACK trk 1.3.42 weaving #7 by cmdr" and parse_ack_text(text).seq == 7
    row = st.add_text(AssembledText(250, 191, 6, text, 3, 1, True), 2.0)
    a, b = st.alerts()
    assert (a.acked_by, a.acked_wall_s) == ("cmdr", 2.0) and b.acked_by is None
    assert row.is_ack and 'level=ack text="GW ACK trk 1.3.42 weaving #7 by cmdr"' in format_plain(row)
    assert "track=" not in format_plain(row)  # the demo counts alert lines by level=... track=...
