"""groundlink.adapters.zenoh_alerts: the structured alert reaches a subscriber on the alerts key."""

from __future__ import annotations

import os

from groundlink.adapters.zenoh_alerts import ZenohAlerts
from groundlink.alerts import RaisedBehaviour, make_alert
from payload import keys
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from payload.wire import Alert, decode
from sitl.demo_procs import free_tcp_port as free_port

TIMEOUT_S = 10.0


def test_alert_published_on_the_alerts_key_decodes_to_the_same_alert():
    swarm = f"gla{os.getpid()}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    pub_settings = ZenohSettings(mode="peer", listen=(ep,))
    sub_settings = ZenohSettings(mode="peer", connect=(ep,))
    with Bus(pub_settings) as pub_bus, Bus(sub_settings) as sub_bus:
        rx = sub_bus.subscribe(keys.alerts_key(swarm))
        sender = ZenohAlerts(pub_bus, swarm)
        assert sender.name == f"zenoh:groundwatch/{swarm}/alerts"
        assert pub_bus.wait_for_subscribers(sender.key, TIMEOUT_S)
        a = make_alert(RaisedBehaviour(42, 12.5, "weaving", "worrying", 1.0, 2.0, 51.3, -2.0, {}), seq=3)
        assert sender.send_alert(a) is None
        got = rx.get(TIMEOUT_S)
        assert got is not None and got.key == sender.key
        msg = decode(got.payload, expect=Alert)
        assert msg == a and keys.parse_key(got.key).kind == "alerts"
