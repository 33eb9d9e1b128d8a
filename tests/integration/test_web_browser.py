"""The operator view in a real browser: a ``groundwatch-groundlink run`` process with ``[web]`` on, fed
fused tracks by a test publisher on Zenoh, an emulated UAV on MAVLink and the alert console's listener;
headless Chromium (Debian's) under Selenium reads the page's DOM and JavaScript state (``window.gw``).

Two ground links: one on plain HTTP without a login (the loopback default: the operator types a name
to acknowledge), with a road map and a UAV; one over TLS with a login, for the refusals and the load
of 1,000 tracks. A screenshot of the first is written to the test's tmp dir, for people to look at, and
with ``GROUNDWATCH_README_SCREENSHOT=1`` to ``docs/operator-view.png`` (the README's): a test run does not
change the checkout otherwise.
"""

from __future__ import annotations

import json
import os
import ssl
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from groundlink.alerts import track_label
from groundlink.console import ConsoleState, MavlinkListener
from groundlink.record import Record
from groundlink.web.auth import hash_password
from groundlink.web.roads import road_lines
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.traffic.sumo_net import NetworkSpec, make_network
from sitl.vehicle import Vehicle, VehicleConfig
from tests.integration import fused_feed as feed
from tests.integration import web_rig as rig
from tests.integration.procs import ProcGroup, free_tcp_port, free_udp_base

pytestmark = pytest.mark.skipif(rig.have_browser() is not None, reason=str(rig.have_browser()))

REPO = Path(__file__).resolve().parents[2]
WEAVER = feed.track_id(1, 7)
ORDINARY = {  # start (x, y) on the grid's streets, heading, speed
    feed.track_id(1, 101): ((0.0, 442.0), 0.0, 10.0),
    feed.track_id(1, 102): ((438.0, 0.0), np.pi / 2, 12.0),
    feed.track_id(1, 103): ((662.0, 640.0), -np.pi / 2, 9.0),
    feed.track_id(1, 104): ((640.0, 218.0), np.pi, 11.0),
    feed.track_id(1, 105): ((222.0, 660.0), -np.pi / 2, 8.0),
}
T_END_S = 58.0


def scene() -> tuple[np.ndarray, dict[int, np.ndarray]]:
    t = np.arange(0.0, T_END_S, feed.T_S)
    w = feed.weaving_states(t, 1.0, start_xy=(10.0, 222.0), heading_rad=0.0)
    end = int(np.flatnonzero(np.isfinite(w[:, 0]))[-1])  # then on along the street at its speed
    w[end + 1:] = feed.straight_states(t[end:], (w[end, 0], w[end, 3]), 0.0, float(w[end, 1]))[1:]
    tracks = {WEAVER: w}
    for tid, (xy, hdg, v) in ORDINARY.items():
        tracks[tid] = feed.straight_states(t, xy, hdg, v)
    return t, tracks


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The plain ground link, its page open in the browser, the scene published once while it watches."""
    tmp = tmp_path_factory.mktemp("web")
    net = make_network(NetworkSpec(kind="grid", size=4, block_m=220.0), tmp / "net")
    procs = ProcGroup()
    vehicle = Vehicle(VehicleConfig(instance=0, tcp_port=0),
                      OrbitFlight((330.0, 330.0), 250.0, 25.0, 400.0), clock=SimClock(speedup=1)).start()
    console_port = free_udp_base(1)
    console = ConsoleState()
    listener = MavlinkListener(f"udpin:127.0.0.1:{console_port}", console).start()
    zport = free_tcp_port()
    cfg = tmp / "groundlink.toml"
    db = tmp / "record.db"
    cfg.write_text(rig.groundlink_toml(db, zport, console_port, uav_url=vehicle.addresses[0], net=net)
                   + "\n[foxglove]\nenabled = true\nport = 0\n")
    browser = pub = None
    try:
        gl = procs.start("groundlink", rig.groundlink_cmd(cfg))
        ready = gl.wait_line(r"READY swarm=\S+ .* web=(\S+) foxglove=(\S+)", 30.0)
        url, fox = ready.group(1), ready.group(2)
        browser = rig.Browser(tmp / "profile")
        browser.driver.get(url)
        browser.wait_js("window.gw && gw.ready && gw.connected && gw.snapshots === 1", 15.0, "page live")
        pub = rig.Publisher(zport)
        assert pub.ready(), "the ground link's subscriber was not seen"
        t, tracks = scene()
        batches = feed.batches(1, t, tracks)
        for b in batches:
            pub.publish(b)
            time.sleep(0.004)  # a feed faster than the fused rate, not a burst the queue must absorb
        gl.wait_line(r"ALERT seq=\d+ GW WORRYING trk 1\.1\.7 weaving", 60.0)
        yield dict(url=url, browser=browser, db=db, gl=gl, net=net, tracks=tracks, t=t, console=console,
                   vehicle=vehicle, tmp=tmp, batches=batches, foxglove=fox)
    finally:
        if browser is not None:
            browser.close()
        if pub is not None:
            pub.close()
        procs.close()
        listener.stop()
        vehicle.stop()


def test_the_page_draws_the_road_network_and_the_uav_with_its_footprint(live):
    b = live["browser"]
    lanes = road_lines(str(live["net"]), rig.ORIGIN, (0.0, 0.0))["lanes"]
    assert lanes > 40 and b.js("return gw.roadLanes") == lanes
    b.wait_js("gw.uavs.size === 1 && gw.uavs.get(1).fp.getLatLngs()[0].length >= 8", 15.0,
              "the UAV and its footprint")
    uav = b.js("const u = gw.uavs.get(1); return {lat: u.lat, lon: u.lon, h: u.h, fp: u.fp.getLatLngs()[0]"
               ".map(p => [p.lat, p.lng])};")
    e, n, u = pymap3d.geodetic2enu(uav["lat"], uav["lon"], rig.ORIGIN[2] + uav["h"], *rig.ORIGIN)
    assert abs(np.hypot(e - 330.0, n - 330.0) - 250.0) < 5.0 and abs(uav["h"] - 400.0) < 2.0  # on its orbit
    fp = np.array(uav["fp"])
    fe, fn, _ = pymap3d.geodetic2enu(fp[:, 0], fp[:, 1], rig.ORIGIN[2], *rig.ORIGIN)
    # gimbal straight down (the emulator's neutral): the footprint surrounds the point below the UAV,
    # ~2 h tan(15 deg) x 2 h tan(10 deg) with the default 30 x 20 deg field of view
    assert abs(np.mean(fe) - e) < 20 and abs(np.mean(fn) - n) < 20
    span = sorted([np.ptp(fe), np.ptp(fn)])
    assert span[0] > 100 and span[1] < 260


def test_tracks_appear_at_the_right_coordinates(live):
    b = live["browser"]
    final = live["batches"][-1]
    tracks = [int(tid) for tid in final.track_id.tolist()]
    last = {tid: final.state[j, [0, 3]] for j, tid in enumerate(tracks)}
    assert WEAVER in last and len(tracks) == 1 + len(ORDINARY)
    labels = [track_label(tid) for tid in tracks]
    b.wait_js(f"{json.dumps(labels)}.every(l => gw.tracks.has(l)) && gw.t_s >= {live['t'][-1] - 0.01}", 10.0,
              "every track at its last position")
    got = b.js("""return arguments[0].map(l => { const t = gw.tracks.get(l), m = t.marker.getLatLng();
        const p = gw.map.latLngToContainerPoint(m), s = gw.map.getSize();
        return [t.lat, t.lon, m.lat, m.lng, p.x, p.y, s.x, s.y, t.pts.length]; });""", labels)
    for tid, row in zip(tracks, got, strict=True):
        lat, lon, _ = pymap3d.enu2geodetic(last[tid][0], last[tid][1], 0.0, *rig.ORIGIN)
        assert abs(row[0] - lat) < 1e-6 and abs(row[1] - lon) < 1e-6, track_label(tid)
        assert (row[2], row[3]) == (row[0], row[1])  # the marker is where the state says
        assert row[8] >= 2  # a trail
    assert b.js("return gw.tracks.size") == len(tracks)
    assert b.js(f"return gw.tracks.get('{track_label(WEAVER)}').level") == 2  # worrying: drawn as alerted


def test_an_alert_appears_within_a_second_of_being_raised(live):
    b = live["browser"]
    with Record(live["db"], readonly=True) as rec:
        alerts = rec.alerts()
    weaving = [a for a in alerts if a.alert.behaviour == "weaving"]
    assert weaving and weaving[0].alert.track_id == WEAVER
    seqs = [a.alert.seq for a in alerts]
    shown = b.wait_js(f"{json.dumps(seqs)}.every(s => gw.alertShownMs[s]) && gw.alertShownMs", 5.0)
    lat_s = [shown[str(a.alert.seq)] / 1e3 - a.written_wall_s for a in alerts]
    assert all(0.0 <= x < 1.0 for x in lat_s), lat_s
    seq = weaving[0].alert.seq
    li = b.driver.find_element("id", f"alert-{seq}")
    text = li.text.lower()
    assert "worrying" in text and "weaving" in text and "track 1.1.7" in text
    assert "std above the noise" in text  # the evidence in words
    order = b.js("return [...document.querySelectorAll('#alerts li')].map(x => +x.dataset.seq)")
    assert order == sorted(seqs, reverse=True)  # newest first


def test_clicking_an_alert_centres_the_map_and_shows_its_history(live):
    b = live["browser"]
    with Record(live["db"], readonly=True) as rec:
        seq = next(a.alert.seq for a in rec.alerts() if a.alert.behaviour == "weaving")
    b.driver.find_element("css selector", f"#alert-{seq} .ev").click()
    label = track_label(WEAVER)
    b.wait_js(f"gw.history && gw.history.track === '{label}' && !document.getElementById('history').hidden",
              5.0, "the history panel")
    c, t = b.js(f"const c = gw.map.getCenter(), t = gw.tracks.get('{label}'); "
                "return [[c.lat, c.lng], [t.lat, t.lon]];")
    e, n, _ = pymap3d.geodetic2enu(c[0], c[1], rig.ORIGIN[2], t[0], t[1], rig.ORIGIN[2])
    assert np.hypot(e, n) < 2.0  # centred on the vehicle
    assert b.js("return document.querySelectorAll('#hist-modes rect.mode-seg').length") >= 2
    h = b.js("return gw.history")
    assert h["alerts"][0]["behaviour"] == "weaving" and len(h["samples"]["t_s"]) > 30
    assert set(h["modes"]["mode"]) <= set(range(9)) and len(set(h["modes"]["mode"])) >= 2  # lane changes


def test_acknowledging_records_who_and_when_and_the_console_sees_it(live):
    b = live["browser"]
    with Record(live["db"], readonly=True) as rec:
        seq = next(a.alert.seq for a in rec.alerts() if a.alert.behaviour == "weaving")
    box = b.driver.find_element("id", "operator")
    box.clear()
    box.send_keys("alice")
    before = time.time()
    b.driver.find_element("css selector", f"#alert-{seq} .ack-btn").click()
    b.wait_js(f"document.querySelector('#alert-{seq} .acked-by')", 5.0, "the acknowledgement shown")
    assert "acknowledged by alice" in b.driver.find_element("css selector", f"#alert-{seq} .acked-by").text
    with Record(live["db"], readonly=True) as rec:
        ack = rec.acks()[seq]
    assert (ack.who, ack.via, ack.peer) == ("alice", "web-nologin", "127.0.0.1")
    assert before <= ack.wall_s <= time.time()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        rows = [r for r in live["console"].alerts() if r.track == "1.1.7" and r.behaviour == "weaving"]
        if rows and rows[0].acked_by == "alice":
            break
        time.sleep(0.05)  # polling the console's state (its thread fills it), not waiting blindly
    assert rows and rows[0].acked_by == "alice", [r.text for r in live["console"].rows()][-5:]
    b.js("const pts = [...gw.tracks.values()].map(t => [t.lat, t.lon]).concat("
         "[...gw.uavs.values()].map(u => [u.lat, u.lon]));"
         "gw.map.fitBounds(gw.roads.getBounds().extend(L.latLngBounds(pts)), {padding: [30, 30]});")
    png = b.driver.get_screenshot_as_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    (live["tmp"] / "operator-view.png").write_bytes(png)
    if os.environ.get("GROUNDWATCH_README_SCREENSHOT"):  # refresh the README's picture on purpose only
        (REPO / "docs" / "operator-view.png").write_bytes(png)


def test_cross_site_requests_are_refused(live):
    url = live["url"]
    req = urllib.request.Request(url + "api/ack", data=b'{"seq": 1, "who": "mallory"}', method="POST",
                                 headers={"Content-Type": "application/json", "Origin": "http://evil.example"})
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=5)
    assert err.value.code == 403
    req = urllib.request.Request(url.replace("127.0.0.1", "attacker.example.com", 1) + "api/picture")
    req.add_header("Host", "attacker.example.com")
    with pytest.raises(urllib.error.HTTPError) as err:  # DNS rebinding: a Host that is not the loopback
        urllib.request.urlopen(urllib.request.Request(url + "api/picture", headers={"Host": "evil.example"}),
                               timeout=5)
    assert err.value.code == 421
    with Record(live["db"], readonly=True) as rec:
        assert all(a.who != "mallory" for a in rec.acks().values())


# ------------------------------------------------------------------------------- TLS and a login


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("web-tls")
    cert, key = rig.self_signed(tmp)
    users = f'users = [{{ name = "cmdr", password_hash = "{hash_password("correct horse")}" }}]'
    web = f'tls_cert_file = "{cert}"\ntls_key_file = "{key}"\n{users}\n'
    zport, console_port = free_tcp_port(), free_udp_base(1)
    cfg = tmp / "groundlink.toml"
    cfg.write_text(rig.groundlink_toml(tmp / "record.db", zport, console_port, web=web))
    procs = ProcGroup()
    browser = pub = None
    try:
        gl = procs.start("groundlink", rig.groundlink_cmd(cfg))
        url = gl.wait_line(r"READY swarm=\S+ .* web=(\S+)", 30.0).group(1)
        assert url.startswith("https://127.0.0.1:")
        browser = rig.Browser(tmp / "profile", accept_insecure_certs=True)
        pub = rig.Publisher(zport)
        assert pub.ready()
        yield dict(url=url, browser=browser, pub=pub, cert=cert, gl=gl, db=tmp / "record.db")
    finally:
        if browser is not None:
            browser.close()
        if pub is not None:
            pub.close()
        procs.close()


def _get(url: str, cert: Path, cookie: str = "") -> tuple[int, str]:
    ctx = ssl.create_default_context(cafile=str(cert))
    req = urllib.request.Request(url, headers={"Cookie": cookie} if cookie else {})
    try:
        with urllib.request.urlopen(req, context=ctx, timeout=5) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode()


def test_an_unauthenticated_request_gets_401_and_reveals_nothing(secure):
    url, cert = secure["url"], secure["cert"]
    for path in ("api/picture", "api/config", "api/roads", "api/track/1.1.7", "static/app.js", "ws", "x"):
        code, body = _get(url + path, cert)
        assert (code, body) == (401, "401: Unauthorized"), path
    code, body = _get(url, cert)
    assert code == 401 and 'name="password"' in body and "track" not in body.lower()
    code, _ = _get(url + "api/picture", cert, cookie="gw_session=forged-token")
    assert code == 401
    with pytest.raises(OSError):  # plain HTTP on the TLS port: the connection is dropped, no answer
        urllib.request.urlopen(url.replace("https:", "http:") + "api/picture", timeout=5)


def test_a_wrong_password_is_refused_then_the_right_one_logs_in(secure):
    b = secure["browser"]
    b.driver.get(secure["url"])
    b.driver.find_element("id", "user").send_keys("cmdr")
    b.driver.find_element("id", "password").send_keys("wrong horse")
    b.driver.find_element("id", "submit").click()
    b.wait_js("document.getElementById('error')", 5.0, "the refusal")
    assert "Wrong name or password" in b.driver.find_element("id", "error").text
    assert b.driver.get_cookie("gw_session") is None and b.js("return window.gw === undefined")
    assert "login refused for 'cmdr'" in secure["gl"].text()
    b.driver.find_element("id", "user").send_keys("cmdr")
    b.driver.find_element("id", "password").send_keys("correct horse")
    b.driver.find_element("id", "submit").click()
    b.wait_js("window.gw && gw.ready && gw.connected", 10.0, "the page after the login")
    cookie = b.driver.get_cookie("gw_session")
    assert cookie["httpOnly"] and cookie["secure"] and cookie["sameSite"] == "Strict"
    assert b.js("return [gw.config.login, gw.config.user]") == [True, "cmdr"]
    assert b.js("return document.getElementById('who-box').hidden") is True


def test_the_page_stays_responsive_at_1000_tracks(secure):
    b, pub = secure["browser"], secure["pub"]
    if not b.js("return !!(window.gw && gw.connected)"):  # run alone: log in first
        b.driver.get(secure["url"])
        b.driver.find_element("id", "user").send_keys("cmdr")
        b.driver.find_element("id", "password").send_keys("correct horse")
        b.driver.find_element("id", "submit").click()
        b.wait_js("window.gw && gw.ready && gw.connected", 10.0, "the page after the login")
    n = 1000
    ids = [feed.track_id(3, 1 + i) for i in range(n)]
    rng = np.random.default_rng(5)
    xy0, v = rng.uniform(-1500, 1500, (n, 2)), rng.uniform(-12, 12, (n, 2))
    t0 = 1000.0
    for k in range(8):
        pub.publish(rig.grid_batch(3, t0 + 0.5 * k, ids, xy0 + 0.5 * k * v, v))
    b.wait_js(f"gw.tracks.size === {n} && gw.t_s >= {t0 + 3.5}", 30.0, "1,000 tracks on the page")
    apply_ms = b.js("return gw.applyMs.slice(-5)")
    per_100_bytes = b.js("return gw.lastBytes") / (n / 100)
    start = time.monotonic()
    assert b.js("return 1 + 1") == 2
    round_trip_s = time.monotonic() - start
    assert max(apply_ms) < 250.0, apply_ms  # one update of 1,000 tracks applied in a fraction of a second
    assert per_100_bytes < 5000, per_100_bytes  # a few kB per update per hundred tracks
    assert round_trip_s < 0.5
    label = track_label(ids[0])
    b.js(f"gw.tracks.get('{label}').marker.fire('click')")
    b.wait_js(f"gw.history && gw.history.track === '{label}'", 5.0, "a click answered at 1,000 tracks")
    print(f"1,000 tracks: apply {max(apply_ms):.1f} ms, {per_100_bytes:.0f} B per 100 tracks per update")


def test_the_ground_link_serves_the_same_picture_to_foxglove(live):
    """[foxglove] on: the ground link's foxglove-sdk server, read with a plain Foxglove-protocol client."""
    import asyncio

    from tests.groundlink.test_foxglove_live import _client

    async def nothing():
        return None

    fox = live["foxglove"]
    assert fox.startswith("ws://127.0.0.1:")
    topics = ["/groundlink/tracks", "/groundlink/roads", "/groundlink/uavs"]
    _, channels, got = asyncio.run(_client(fox, topics, nothing, lambda: None, want=1, timeout_s=15.0))
    final = live["batches"][-1]
    fixes = {f.frame_id: f for f in got["/groundlink/tracks"][-1][1].fixes}
    assert set(fixes) == {track_label(int(t)) for t in final.track_id.tolist()}
    j = final.track_id.tolist().index(WEAVER)
    lat, lon, _ = pymap3d.enu2geodetic(final.state[j, 0], final.state[j, 3], 0.0, *rig.ORIGIN)
    assert abs(fixes["1.1.7"].latitude - lat) < 1e-6 and abs(fixes["1.1.7"].longitude - lon) < 1e-6
    assert {kv.key: kv.value for kv in fixes["1.1.7"].metadata}["alert"] == "worrying"
    lanes = road_lines(str(live["net"]), rig.ORIGIN, (0.0, 0.0))["lanes"]
    assert len(got["/groundlink/roads"][0][1].entities[0].lines) == lanes
    assert got["/groundlink/uavs"][0][1].frame_id == "uav1"
