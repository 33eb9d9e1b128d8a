"""The Foxglove live view against a plain WebSocket client (aiohttp's) speaking Foxglove's protocol
(subprotocol ``foxglove.sdk.v1``, the SDK's name for the Foxglove WebSocket protocol: serverInfo and
advertise as JSON, subscribe, binary message data 0x01 | subscription u32 | log time u64 | payload), its
protobuf payloads decoded from the schema the server advertised."""

from __future__ import annotations

import asyncio
import base64
import json
import struct

import numpy as np
import pymap3d
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from groundlink.adapters.foxglove_live import FoxgloveLive
from groundlink.web.picture import Picture

ORIGIN = (51.35, -2.0, 120.0)


def _decoder(schema_name: str, schema_b64: str):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def _client(url: str, topics: list[str], ready, feed, want: int, timeout_s: float = 10.0):
    import aiohttp

    got: dict[str, list] = {t: [] for t in topics}
    async with aiohttp.ClientSession() as s, s.ws_connect(url, protocols=("foxglove.sdk.v1",)) as ws:
        assert ws.protocol == "foxglove.sdk.v1"
        channels, subs, info = {}, {}, None
        deadline = asyncio.get_running_loop().time() + timeout_s
        fed = False
        while sum(len(v) >= want for v in got.values()) < len(topics):
            left = deadline - asyncio.get_running_loop().time()
            if left <= 0:
                counts = {k: len(v) for k, v in got.items()}
                raise AssertionError(f"not all of {topics} within {timeout_s} s: {counts}")
            msg = await ws.receive(timeout=left)
            if msg.type == aiohttp.WSMsgType.TEXT:
                m = json.loads(msg.data)
                if m["op"] == "serverInfo":
                    info = m
                elif m["op"] == "advertise":
                    for ch in m["channels"]:
                        channels[ch["id"]] = ch
                    new = [{"id": len(subs) + 1 + i, "channelId": ch["id"]} for i, ch in
                           enumerate(c for c in m["channels"] if c["topic"] in topics)]
                    for sub in new:
                        ch = channels[sub["channelId"]]
                        subs[sub["id"]] = (ch["topic"], _decoder(ch["schemaName"], ch["schema"]))
                    if new:
                        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if not fed and len(subs) == len(topics):
                        fed = True
                        await ready()  # the server has taken the subscriptions (its own task)
                        feed()
            elif msg.type == aiohttp.WSMsgType.BINARY:
                op, sub_id, log_ns = struct.unpack_from("<BIQ", msg.data)
                assert op == 1
                topic, cls = subs[sub_id]
                got[topic].append((log_ns, cls.FromString(msg.data[13:])))
            else:
                raise AssertionError(f"unexpected {msg.type}")
    return info, channels, got


@pytest.fixture
def live():
    pic = Picture(ORIGIN)
    fg = FoxgloveLive(pic, port=0, update_interval_s=0.05)
    url = fg.start()
    try:
        yield pic, fg, url
    finally:
        fg.stop()


def test_tracks_and_alerts_reach_a_foxglove_client(live):
    pic, fg, url = live
    assert url.startswith("ws://127.0.0.1:")
    xy = np.array([[100.0, 50.0], [-20.0, 300.0]])

    def feed():
        pic.on_tracks(12.5, [5, 6], xy)
        pic.on_modes(5, np.array([12.0]), np.array([7]))
        pic.on_alert(3, 5, 12.5, "worrying", "weaving", 51.3505, -1.998, "GW WORRYING trk 5 weaving x",
                     {"weave_z": 3.2})

    async def ready(timeout_s: float = 5.0):
        end = asyncio.get_running_loop().time() + timeout_s
        while not all(fg.ch[k].has_sinks() for k in ("tracks", "alerts", "tracks_scene")):
            assert asyncio.get_running_loop().time() < end, "the subscriptions were not taken"
            await asyncio.sleep(0.01)

    topics = ["/groundlink/tracks", "/groundlink/alerts", "/groundlink/tracks/scene"]
    info, channels, got = asyncio.run(_client(url, topics, ready, feed, want=1))
    assert info["name"] == "groundwatch-groundlink"
    topics = {c["topic"]: c for c in channels.values()}
    assert topics["/groundlink/tracks"]["schemaName"] == "foxglove.LocationFixes"
    assert topics["/groundlink/tracks/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert topics["/groundlink/alerts"]["schemaName"] == "foxglove.Log"
    fixes = got["/groundlink/tracks"][-1][1].fixes
    by = {f.frame_id: f for f in fixes}
    lat, lon, _ = pymap3d.enu2geodetic(xy[:, 0], xy[:, 1], 0.0, *ORIGIN)
    assert abs(by["5"].latitude - lat[0]) < 1e-9 and abs(by["6"].longitude - lon[1]) < 1e-9
    meta5 = {kv.key: kv.value for kv in by["5"].metadata}
    assert meta5 == {"mode": "right lane change", "alert": "worrying"}
    log = got["/groundlink/alerts"][0][1]
    assert log.level == 4 and "weaving" in log.message and "3.2 std above the noise" in log.message  # ERROR
    scene = got["/groundlink/tracks/scene"][-1][1]
    ents = {e.id: e for e in scene.entities}
    assert ents["track/6"].spheres[0].pose.position.x == pytest.approx(-20.0)
    assert ents["track/6"].frame_id == "enu" and ents["track/6"].texts[0].text == "6"
