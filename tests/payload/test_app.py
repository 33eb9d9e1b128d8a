"""payload.app driven step by step in process: a fake autopilot link, a fake wall clock, a real (isolated)
Zenoh session. Pose lost and back (counted, STATUSTEXT at a bounded rate), refusals by reason, peers'
tracks fused and dropped when their token goes; plus the boot counter, the conversion and the CLI."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from payload import keys, wire
from payload.adapters.sd_notify import Notifier
from payload.adapters.zenoh_bus import AliveEvent, Received
from payload.app import PayloadApp, RateLimiter, _summary, link_config
from payload.cli import main
from payload.config import parse_config
from payload.conversion import detections_to_ground
from payload.maths.frames import NED_TO_ENU
from payload.maths.measurement import enu_to_spherical, spherical_to_ground
from payload.tracking.ids import make_track_id, split_track_id

EXAMPLE = Path(__file__).resolve().parents[2] / "systemd" / "payload.example.toml"
UAV_POS = np.array([400.0, 700.0, 500.0])
TARGET = np.array([1000.0, 700.0, 0.0])
SWARM = f"app{os.getpid() % 100000}"


class FakeLink:
    state = "up"

    def __init__(self):
        self.texts: list[tuple[str, int]] = []
        self.closed = False

    def poll(self) -> int:
        return 0

    def send_statustext(self, text: str, severity: int) -> bool:
        self.texts.append((text, severity))
        return True

    def counters_snapshot(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        self.closed = True


class Wall:
    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def app(tmp_path):
    cfg = parse_config(
        {
            "uav": {"id": 1, "swarm": SWARM},
            "mavlink": {"url": "udpin:127.0.0.1:14550", "statustext_interval_s": 10.0},
            "pose": {"mount": "earth", "max_gap_s": 0.5, "max_wait_s": 0.5},
            "zenoh": {"listen": [], "connect": [], "gossip_scouting": False},
            "process": {"state_directory": str(tmp_path / "state")},
        }
    )
    link = FakeLink()
    wall = Wall()
    a = PayloadApp(cfg, link_factory=lambda c, p, log: link, notifier=Notifier({}), wall=wall)
    a._start()
    a.fake_link, a.fake_wall = link, wall
    yield a
    a._shutdown()


def scan(t_s: float, uav_id: int = 1) -> wire.DetectionBatch:
    r, az, el = enu_to_spherical((TARGET - UAV_POS)[None, :], NED_TO_ENU)
    return wire.DetectionBatch(
        uav_id=uav_id,
        t_s=t_s,
        range_m=r,
        azimuth_rad=az,
        elevation_rad=el,
        sigma_range_m=np.full(1, 10.0),
        sigma_azimuth_rad=np.full(1, 5e-3),
        sigma_elevation_rad=np.full(1, 5e-3),
    )


def deliver(app: PayloadApp, key: str, payload: bytes) -> None:
    sample = Received(key, payload, 0.0)
    if key.endswith("/detections"):
        app._on_detections(sample)
    else:
        app._on_tracks(sample)
    app._process_pending()


def poses(app: PayloadApp, t0: float, t1: float) -> None:
    for t in np.arange(t0, t1 + 1e-9, 0.1):
        app.pose.add_position_enu(float(t), UAV_POS)


def test_scans_become_tracks_pose_loss_is_counted_told_and_recovers(app):
    key = keys.detections_key(SWARM, 1)
    poses(app, 0.0, 5.0)
    for k in range(1, 11):
        deliver(app, key, wire.encode(scan(0.5 * k)))
    c = app.counters
    assert c.scans == 10 and c.measurements == 10 and c.stale_pose_batches == 0
    assert c.tracks_local == 1 and c.local_published == 10
    tracks = app.tracker.tracks(confirmed_only=True)
    assert np.allclose(tracks.position[0], TARGET[:2], atol=1.0)
    uav, boot, _ = split_track_id(tracks.track_id[0])
    assert int(uav) == 1 and int(boot) == app.boot
    assert (app.config.state_path / "boot").read_text() == f"{app.boot}\n"

    # the pose stops at 5.0: a scan at 5.5 waits (its pose may come), then counts as stale
    deliver(app, key, wire.encode(scan(5.5)))
    assert c.stale_pose_batches == 0 and len(app._pending) == 1
    app.fake_wall.t += 0.6
    app._process_pending()
    assert c.stale_pose_batches == 1 and c.stale_reasons["position_stale"] == 1
    assert [t for t, _ in app.fake_link.texts] == ["GW: no pose (position_stale), 1 scans unused"]
    for k in range(12, 16):  # more stale scans within the STATUSTEXT interval: counted, not told
        deliver(app, key, wire.encode(scan(0.5 * k)))
        app.fake_wall.t += 0.6
        app._process_pending()
    assert c.stale_pose_batches == 5 and len(app.fake_link.texts) == 1
    app.fake_wall.t += 10.0  # the interval passes: told again, with the count
    deliver(app, key, wire.encode(scan(8.0)))
    app.fake_wall.t += 0.6
    app._process_pending()
    assert app.fake_link.texts[-1][0] == "GW: no pose (position_stale), 6 scans unused"
    # the pose comes back: the next scan is measured, and the autopilot is told
    poses(app, 8.1, 10.0)
    deliver(app, key, wire.encode(scan(8.5)))
    assert c.scans == 11 and app.fake_link.texts[-1][0] == "GW: pose back after 6 scans"
    assert "stale_pose=6[position_stale=6]" in app.status_line()


def test_a_backlog_of_scans_polls_the_link_for_their_pose_before_giving_up(app, monkeypatch):
    # two scans queued while the loop was busy for longer than pose.max_wait_s; their pose has reached
    # the link's socket but was not read yet: the loop reads it (poll) instead of dropping them
    key = keys.detections_key(SWARM, 1)
    poses(app, 0.0, 5.0)
    for t in (5.5, 6.0):
        app._on_detections(Received(key, wire.encode(scan(t)), 0.0))
    app.fake_wall.t += 1.0
    monkeypatch.setattr(app.link, "poll", lambda: poses(app, 5.1, 6.5) or 0)
    app._process_pending()
    assert app.counters.scans == 2 and app.counters.stale_pose_batches == 0 and not app._pending


def test_refusals_are_counted_by_reason_and_do_not_stop_tracking(app):
    key = keys.detections_key(SWARM, 1)
    poses(app, 0.0, 3.0)
    deliver(app, key, wire.encode(scan(1.0)))
    deliver(app, key, b"garbage")
    deliver(app, key, wire.encode(scan(1.5, uav_id=2)))
    deliver(app, key, wire.encode(scan(0.5)))  # older than the last scan used
    deliver(app, key, wire.encode(scan(1.0)))  # the same scan again
    deliver(app, keys.tracks_key(SWARM, 2, "local"), b"\x00" * 40)
    deliver(app, f"groundwatch/{SWARM}/uav/99/tracks/local", b"")
    deliver(app, key, wire.encode(scan(2.0)))
    c = app.counters
    assert dict(c.refused_detections) == {
        "bad_magic": 1,
        "key_mismatch": 1,
        "time_backwards": 1,
        "duplicate_time": 1,
    }
    assert dict(c.refused_tracks) == {"bad_magic": 1, "bad_key": 1}
    assert c.scans == 2
    line = app.status_line()
    assert "refused=bad_magic=1,duplicate_time=1,key_mismatch=1,time_backwards=1 " in line
    assert "peer_refused=bad_key=1,bad_magic=1 " in line
    # refusals reach the autopilot at a bounded rate: one text per reason per interval
    assert sorted(t for t, _ in app.fake_link.texts) == sorted(
        f"GW: detections refused: {r} (1)"
        for r in ("bad_magic", "key_mismatch", "time_backwards", "duplicate_time")
    )


def test_peer_tracks_are_fused_until_its_token_goes(app):
    key = keys.detections_key(SWARM, 1)
    poses(app, 0.0, 10.0)
    app._on_alive(AliveEvent(keys.alive_key(SWARM, "payload", "uav2"), True, 0.0))
    assert app._alive == {2}
    peer_id = make_track_id(2, 0, np.array([5]))
    for k in range(1, 11):
        t = 0.5 * k
        state = np.array([[TARGET[0] + 1.0, 0.0, 0.0, TARGET[1] - 1.0, 0.0, 0.0]])
        peer = wire.TrackBatch(
            uav_id=2,
            kind="local",
            t_s=t,
            track_id=peer_id,
            state=state,
            covariance=np.diag([9.0, 1.0, 1.0, 9.0, 1.0, 1.0])[None],
        )
        deliver(app, keys.tracks_key(SWARM, 2, "local"), wire.encode(peer))
        deliver(app, key, wire.encode(scan(t)))
    fused = app.last_fused
    assert fused is not None and len(fused) == 1 and int(fused.contributors[0]) == 0b11
    assert app.counters.peer_batches == 10 and app.counters.fused_published >= 9
    by_uavs = app.counters.fused_by_uavs  # the fusions by how many UAVs counted: this one and UAV 2
    assert sum(by_uavs.values()) == app.counters.fused_published and by_uavs["2"] >= 8
    assert f"fused_uavs={_summary(by_uavs)} " in app.status_line()
    app._on_alive(AliveEvent(keys.alive_key(SWARM, "payload", "uav2"), False, 0.0))
    assert app._alive == set() and 2 not in app._batches
    deliver(app, key, wire.encode(scan(5.5)))
    assert int(app.last_fused.contributors[0]) == 0b01 and app.last_fused.active_uavs == (1,)
    # own liveliness and our own publications are not peers
    app._on_alive(AliveEvent(keys.alive_key(SWARM, "payload", "uav1"), True, 0.0))
    assert app._alive == set()


def test_rate_limiter():
    wall = Wall()
    r = RateLimiter(5.0, wall)
    assert r.ready("a") and not r.ready("a") and r.ready("b")
    wall.t += 5.0
    assert r.ready("a")
    r.reset("a")
    assert r.ready("a")


def test_conversion_is_the_sensor_position_plus_eq_5_6():
    b = scan(1.0)
    z, R = detections_to_ground(b, UAV_POS, NED_TO_ENU, "linearised")
    off, R2 = spherical_to_ground(
        b.range_m, b.azimuth_rad, b.elevation_rad, 10.0, 5e-3, 5e-3, NED_TO_ENU, "linearised"
    )
    assert np.allclose(z, UAV_POS[:2] + off) and np.allclose(R, R2)
    assert np.allclose(z[0], TARGET[:2], atol=1e-6)
    with pytest.raises(ValueError, match="sensor_pos_enu"):
        detections_to_ground(b, np.array([np.nan, 0.0, 0.0]), NED_TO_ENU)


def test_link_config_asks_for_what_the_mount_needs():
    base = {"uav": {"id": 1}, "mavlink": {"url": "udpin:127.0.0.1:14550", "stream_hz": 8.0}}
    earth = link_config(parse_config({**base, "pose": {"mount": "earth"}}))
    assert set(earth.stream_rates_hz) == {"GLOBAL_POSITION_INT", "SYSTEM_TIME"}
    gimbal = link_config(parse_config(base))
    assert gimbal.stream_rates_hz["GIMBAL_DEVICE_ATTITUDE_STATUS"] == 8.0
    assert gimbal.stream_rates_hz["ATTITUDE_QUATERNION"] == 8.0 and gimbal.system_id is None
    ts = link_config(parse_config({**base, "mavlink": {**base["mavlink"], "clock": "timesync"}}))
    assert ts.timesync_interval_s == 1.0 and "SYSTEM_TIME" not in ts.stream_rates_hz


def test_cli_check_overrides_and_refusal(capsys):
    assert (
        main(
            [
                "--config",
                str(EXAMPLE),
                "--check",
                "--uav-id",
                "9",
                "--origin",
                "50,-1,10",
                "--set",
                "tracker.sigma_m=1.5",
                "--set",
                "pose.mount=earth",
            ]
        )
        == 0
    )
    assert "uav 9" in capsys.readouterr().out
    assert main(["--config", str(EXAMPLE), "--check", "--set", "tracker.confirm_m=99"]) == 2
    err = capsys.readouterr().err
    assert "tracker.confirm_m: 99: " in err
    assert main(["--config", str(EXAMPLE), "--check", "--origin", "50,-1"]) == 2
    assert "--origin: '50,-1': must be LAT,LON,ALT" in capsys.readouterr().err
    assert main(["--check", "--mavlink", "udpin:127.0.0.1:14550"]) == 2  # no uav id
    assert "uav.id: None: required" in capsys.readouterr().err


def _peer_batch(t_s: float, uav_id: int = 2, track_uav: int | None = None) -> wire.TrackBatch:
    tid = make_track_id(track_uav or uav_id, 0, np.array([5]))
    state = np.array([[TARGET[0], 0.0, 0.0, TARGET[1], 0.0, 0.0]])
    return wire.TrackBatch(
        uav_id=uav_id,
        kind="local",
        t_s=t_s,
        track_id=tid,
        state=state,
        covariance=np.diag([9.0, 1.0, 1.0, 9.0, 1.0, 1.0])[None],
    )


def test_peer_batches_are_ordered_and_spoofed_ones_refused(app):
    key = keys.tracks_key(SWARM, 2, "local")
    poses(app, 0.0, 3.0)
    deliver(app, keys.detections_key(SWARM, 1), wire.encode(scan(1.0)))
    for t in (1.0, 2.0, 1.5):  # a late batch slots in
        deliver(app, key, wire.encode(_peer_batch(t)))
    assert [b.t_s for b in app._batches[2]] == [1.0, 1.5, 2.0]
    deliver(app, key, wire.encode(_peer_batch(1.5)))
    deliver(app, key, wire.encode(_peer_batch(1.0e6)))  # a wild time would sit in the history for ever
    deliver(app, key, wire.encode(_peer_batch(2.5, track_uav=1)))  # uav 2 claiming uav 1's ids
    assert dict(app.counters.refused_tracks) == {"duplicate_time": 1, "time_ahead": 1, "foreign_track_id": 1}
    assert app.counters.peer_batches == 3


def test_scans_without_a_pose_still_keep_our_time_for_the_peers(app):
    # the pose stops at 1 s; our scans go on to 30 s unused: a peer's batch at 29 s is in time, not ahead
    key = keys.tracks_key(SWARM, 2, "local")
    poses(app, 0.0, 1.0)
    deliver(app, keys.detections_key(SWARM, 1), wire.encode(scan(1.0)))
    for t in np.arange(1.5, 30.01, 0.5):
        deliver(app, keys.detections_key(SWARM, 1), wire.encode(scan(float(t))))
        app.fake_wall.t += 1.0
        app._process_pending()
    assert app.counters.stale_pose_batches > 50 and app.counters.scans == 1
    deliver(app, key, wire.encode(_peer_batch(29.0)))
    assert dict(app.counters.refused_tracks) == {} and app.counters.peer_batches == 1
