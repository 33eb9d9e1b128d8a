"""Zenoh access control for one swarm (zenoh 1.x ``access_control``), keyed by certificate common name.

With mutual TLS (payload.adapters.zenoh_bus.TlsSettings) every link's remote end is known by the
common name of its CA-signed certificate (payload.adapters.zenoh_certs): ``uav<N>`` for UAV N's
payload (and its sensor), ``groundlink`` for the ground link. The policy, default deny:

- ``uav<N>`` may put (and delete) only under ``groundwatch/<swarm>/uav/<N>/**`` (its detections
  and tracks; payload.keys);
- only ``groundlink`` may put on ``groundwatch/<swarm>/alerts``;
- every named process may subscribe to ``groundwatch/<swarm>/**`` (and is sent its puts: egress)
  and declare / watch liveliness tokens under ``groundwatch/<swarm>/alive/**``;
- ``routers`` (e.g. a zenohd's certificate) may forward any put of the swarm: a router must then
  run with this same policy, or it launders a rogue's puts.

Zenoh matches a rule's subject against the *remote* end of a link in both flows, so the put
rules are ingress only (who may send me what); egress puts go to every member. A subscriber's process
drops a put arriving from a link whose certificate has no right to that key, whatever the sender's
own configuration says (tests/payload/test_zenoh_tls.py). Put the result in ``ZenohSettings.extra``
as ``{"access_control": swarm_access_control(...)}``.
"""

from __future__ import annotations

from collections.abc import Iterable

from payload import keys
from payload.adapters.zenoh_certs import GROUNDLINK_NAME, uav_name

FLOWS = ["ingress", "egress"]
PUT_MESSAGES = ["put", "delete"]
READ_MESSAGES = ["declare_subscriber"]
ALIVE_MESSAGES = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"]


def swarm_access_control(
    swarm: str,
    uav_ids: Iterable[int],
    *,
    readers: Iterable[str] = (),
    routers: Iterable[str] = (),
) -> dict[str, object]:
    """The ``access_control`` table of the module doc for UAVs ``uav_ids`` (each 1..64) of ``swarm``;
    ``readers``: further certificate names that may only subscribe (e.g. ``console``)."""
    prefix = keys.swarm_prefix(swarm)
    ids = sorted({keys._check_uav_id(u) for u in uav_ids})  # noqa: SLF001 - the key space's own check
    readers, routers = list(readers), list(routers)
    for name in (*readers, *routers):
        if not isinstance(name, str) or not name:
            raise ValueError(f"readers/routers: {name!r}: must be a certificate common name")
    everyone = [uav_name(u) for u in ids] + [GROUNDLINK_NAME, *readers, *routers]

    def rule(rid: str, messages: list[str], exprs: list[str], flows: list[str] = FLOWS) -> dict[str, object]:
        return {"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": exprs}

    rules = [
        rule("read", READ_MESSAGES, [f"{prefix}/**"]),
        rule("deliver", PUT_MESSAGES, [f"{prefix}/**"], ["egress"]),
        rule("alive", ALIVE_MESSAGES, [f"{prefix}/alive/**"]),
        rule("alerts", PUT_MESSAGES, [keys.alerts_key(swarm)], ["ingress"]),
    ]
    subjects: list[dict[str, object]] = [
        {"id": "everyone", "cert_common_names": everyone},
        {"id": GROUNDLINK_NAME, "cert_common_names": [GROUNDLINK_NAME]},
    ]
    policies: list[dict[str, object]] = [
        {"id": "everyone_reads", "rules": ["read", "alive", "deliver"], "subjects": ["everyone"]},
        {"id": "groundlink_alerts", "rules": ["alerts"], "subjects": [GROUNDLINK_NAME]},
    ]
    for u in ids:
        name = uav_name(u)
        rules.append(rule(f"{name}_put", PUT_MESSAGES, [f"{prefix}/uav/{u}/**"], ["ingress"]))
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": f"{name}_own", "rules": [f"{name}_put"], "subjects": [name]})
    if routers:
        rules.append(rule("forward", PUT_MESSAGES, [f"{prefix}/**"], ["ingress"]))
        subjects.append({"id": "routers", "cert_common_names": routers})
        policies.append({"id": "routers_forward", "rules": ["forward"], "subjects": ["routers"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
