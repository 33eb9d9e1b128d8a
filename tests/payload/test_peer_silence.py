"""payload.app's peer-silence detector (issue 7): a peer whose liveliness token is present but whose local
track batches stopped for > PEER_SILENT_FACTOR x fusion.peer_timeout_s (wall) is counted ``peer_silent``
and logged once per episode as a WARNING naming it; a batch or the token's going ends the episode.
Driven step by step with a fake link and a fake wall clock, as tests/payload/test_app.py."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from payload import keys, wire
from payload.adapters.sd_notify import Notifier
from payload.adapters.zenoh_bus import AliveEvent, BusError, Received
from payload.app import LOGGER_NAME, PEER_SILENT_FACTOR, REOPEN_AFTER_FACTOR, PayloadApp
from payload.config import parse_config
from payload.tracking.ids import make_track_id

SWARM = f"sil{os.getpid() % 100000}"
PEER_TIMEOUT_S = 2.0
LIMIT_S = PEER_SILENT_FACTOR * PEER_TIMEOUT_S
REOPEN_S = REOPEN_AFTER_FACTOR * PEER_TIMEOUT_S


class FakeLink:
    state = "up"

    def poll(self) -> int:
        return 0

    def send_statustext(self, text: str, severity: int) -> bool:
        return True

    def counters_snapshot(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        pass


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
            "mavlink": {"url": "udpin:127.0.0.1:14550"},
            "pose": {"mount": "earth"},
            "fusion": {"peer_timeout_s": PEER_TIMEOUT_S},
            "zenoh": {"listen": [], "connect": [], "gossip_scouting": False},
            "process": {"state_directory": str(tmp_path / "state")},
        }
    )
    wall = Wall()
    a = PayloadApp(cfg, link_factory=lambda c, p, log: FakeLink(), notifier=Notifier({}), wall=wall)
    a._start()
    a.fake_wall = wall
    yield a
    a._shutdown()


def alive(app: PayloadApp, uav: int, present: bool) -> None:
    app._on_alive(AliveEvent(keys.alive_key(SWARM, "payload", f"uav{uav}"), present, 0.0))


def batch(app: PayloadApp, uav: int, t_s: float, kind: str = "local") -> None:
    msg = wire.TrackBatch(
        uav_id=uav,
        kind=kind,
        t_s=t_s,
        track_id=make_track_id(uav, 0, np.array([5])),
        state=np.zeros((1, 6)),
        covariance=np.eye(6)[None],
    )
    app._on_tracks(Received(keys.tracks_key(SWARM, uav, kind), wire.encode(msg), 0.0))


def warnings_about(caplog, uav: int) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.levelno == logging.WARNING and f"peer uav {uav} silent" in r.getMessage()]


def test_fusion_peer_timeout_is_what_the_fixture_set(app):
    assert app.config.fusion.fusion.peer_timeout_s == PEER_TIMEOUT_S


def test_a_live_peer_whose_batches_stop_is_counted_and_logged_once_per_episode(app, caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    alive(app, 2, True)
    for k in range(5):  # batches every second: never silent
        app.fake_wall.t += 1.0
        batch(app, 2, 0.5 * k)
        app.step()
    assert app.counters.peer_silent == 0 and not warnings_about(caplog, 2)
    app.fake_wall.t += LIMIT_S - 0.1  # just under the limit: not yet
    app.step()
    assert app.counters.peer_silent == 0
    app.fake_wall.t += 0.2
    app.step()
    assert app.counters.peer_silent == 1
    logged = warnings_about(caplog, 2)
    assert len(logged) == 1 and "token present" in logged[0]
    for _ in range(10):  # the same episode: neither counted nor logged again
        app.fake_wall.t += 5.0
        app.step()
    assert app.counters.peer_silent == 1 and len(warnings_about(caplog, 2)) == 1
    assert "peer_silent=1" in app.status_line()
    batch(app, 2, 10.0)  # a batch ends the episode; a new silence is a new one
    app.step()
    app.fake_wall.t += LIMIT_S + 0.1
    app.step()
    assert app.counters.peer_silent == 2 and len(warnings_about(caplog, 2)) == 2


def test_a_live_peer_that_never_sends_is_silent_from_its_join(app, caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    alive(app, 3, True)
    app.fake_wall.t += LIMIT_S + 0.1
    app.step()
    assert app.counters.peer_silent == 1 and len(warnings_about(caplog, 3)) == 1


def test_fused_batches_do_not_count_as_heard_and_a_gone_token_ends_the_watch(app):
    alive(app, 2, True)
    for _ in range(4):  # only fused batches (label hints): its local tracks are what fusion needs
        app.fake_wall.t += 0.5 * LIMIT_S
        batch(app, 2, app.fake_wall.t - 1000.0, kind="fused")
        app.step()
    assert app.counters.peer_silent == 1
    alive(app, 2, False)  # left: no longer watched, however long
    app.fake_wall.t += 10 * LIMIT_S
    app.step()
    assert app.counters.peer_silent == 1
    alive(app, 2, True)  # back: watched from its join again
    app.fake_wall.t += 0.5 * LIMIT_S
    app.step()
    assert app.counters.peer_silent == 1
    app.fake_wall.t += 0.5 * LIMIT_S + 0.1
    app.step()
    assert app.counters.peer_silent == 2


def test_silence_needs_the_token_batches_of_a_peer_not_alive_are_not_watched(app):
    batch(app, 4, 1.0)  # no token: its batches do not count for fusion, and no silence is watched
    app.fake_wall.t += 10 * LIMIT_S
    app.step()
    assert app.counters.peer_silent == 0 and 4 not in app._peer_heard


def scanning(app: PayloadApp) -> None:
    """This UAV publishing its local tracks now (its sensor scanning), as _publish_local notes it."""
    app._published_at = app.fake_wall.t


def step_scanning(app: PayloadApp, dt_s: float, peers: tuple[int, ...] = (2,)) -> None:
    """dt_s later, this UAV scanning; after a reopen, the new session's liveliness history announces
    ``peers`` (their tokens present), as Bus.watch_alive(history=True) does."""
    app.fake_wall.t += dt_s
    scanning(app)
    before = app.counters.zenoh_reopened
    app.step()
    if app.counters.zenoh_reopened > before:
        for uav in peers:
            alive(app, uav, True)


def test_a_silent_peer_reopens_the_session_at_once_then_with_a_doubling_interval(app, caplog):
    """The way out of a session left split after a heal (eclipse-zenoh/zenoh#2806): reopened (a new
    zid, the subscriptions kept) when a peer that had sent goes silent while this UAV scans, again after
    REOPEN_S, 2 REOPEN_S, ... while it stays silent; a batch from it ends that, and the next silence
    reopens at once again."""
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    zid = app.bus.zid()
    alive(app, 2, True)
    batch(app, 2, 0.5)
    step_scanning(app, LIMIT_S + 0.1)
    assert app.counters.zenoh_reopened == 1 and app.bus.zid() != zid
    assert any("zenoh session reopened (silent peer(s) [2])" in r.getMessage() for r in caplog.records)
    reopened_at = []
    for _ in range(int(8 * REOPEN_S)):  # 8 REOPEN_S of silence: reopens after 1, then 2 and 4 more
        before = app.counters.zenoh_reopened
        step_scanning(app, 1.0)
        if app.counters.zenoh_reopened > before:
            reopened_at.append(app.fake_wall.t)
    gaps = np.diff([app.fake_wall.t - 8 * REOPEN_S, *reopened_at])
    assert np.allclose(gaps, [REOPEN_S, 2 * REOPEN_S, 4 * REOPEN_S], atol=1.0), gaps
    assert app.counters.peer_silent == 1 and "zenoh_reopened=4" in app.status_line()
    batch(app, 2, 1.0)  # heard again: the next silence starts the schedule from the beginning
    step_scanning(app, 0.0)
    step_scanning(app, LIMIT_S + 0.1)
    assert app.counters.peer_silent == 2 and app.counters.zenoh_reopened == 5
    batch(app, 2, 2.0)  # the reopened session still takes the subscriptions' samples: tracks arrive
    assert app._peer_heard[2] == app.fake_wall.t


def test_no_reopen_for_a_quiet_sky_or_a_peer_that_never_sent(app):
    """Silence alone is not a split: a peer that never sent since its join, or every peer quiet while
    this UAV publishes nothing either (no traffic, the sensor off), leaves the session alone; counted
    ``peer_silent`` all the same."""
    alive(app, 3, True)  # never sends
    for _ in range(5):
        step_scanning(app, REOPEN_S)
    assert app.counters.peer_silent == 1 and app.counters.zenoh_reopened == 0
    alive(app, 2, True)
    batch(app, 2, 0.5)
    for _ in range(5):  # peer 2 silent too, but this UAV is not scanning either
        app.fake_wall.t += REOPEN_S
        app.step()
    assert app.counters.peer_silent == 2 and app.counters.zenoh_reopened == 0
    step_scanning(app, 0.1)  # this UAV scans again, peer 2 (which had sent) still silent: a split
    assert app.counters.zenoh_reopened == 1


def test_a_reopen_that_fails_is_counted_and_the_payload_goes_on(app, monkeypatch):
    def refuse() -> None:
        raise BusError("zenoh.open (peer) failed: no")

    monkeypatch.setattr(app.bus, "reopen", refuse)
    alive(app, 2, True)
    batch(app, 2, 0.5)
    step_scanning(app, LIMIT_S + 0.1)
    assert app.counters.errors["zenoh_reopen"] == 1 and app.counters.zenoh_reopened == 0
    step_scanning(app, REOPEN_S + 0.1)  # tried again when due
    assert app.counters.errors["zenoh_reopen"] == 2
    batch(app, 2, 1.0)
    app.step()
    assert app.counters.peer_silent == 1 and app._peer_heard[2] == app.fake_wall.t


def test_a_peer_whose_token_the_reopened_session_does_not_show_is_gone(app, caplog):
    """A token the old session still held but the new one's liveliness history does not announce
    was a ghost: after a peer time-out the peer is taken as gone (its tracks no longer count)."""
    caplog.set_level(logging.WARNING, logger=LOGGER_NAME)
    alive(app, 2, True)
    alive(app, 3, True)
    batch(app, 2, 0.5)
    batch(app, 3, 0.5)
    step_scanning(app, LIMIT_S + 0.1, peers=(3,))  # reopened; only 3 announced on the new session
    assert app.counters.zenoh_reopened == 1 and app._alive == {2, 3}
    step_scanning(app, PEER_TIMEOUT_S + 0.1, peers=())
    assert app._alive == {3}
    assert any("peer uav 2 gone" in r.getMessage() for r in caplog.records)
