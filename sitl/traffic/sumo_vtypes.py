"""The vehicle mix of live SUMO traffic: an additional file of vehicle types (an adapter: writes XML).

Five types with SUMO's class defaults for length and acceleration, the sublane lane-change model's
parameters (``lcSublane``, ``maxSpeedLat``, ``latAlignment``; SUMO documentation,
"Simulation/SublaneModel") and a speed factor drawn per vehicle (``speedFactor`` a normal of mean 1,
sd 0.1, clipped to [0.8, 1.2]: drivers who do not all keep the limit, so that overtakes happen):

==========  =============  ======  ======  =========================================================
id          vClass         length  share   notes
==========  =============  ======  ======  =========================================================
car         passenger      4.5 m   0.70    the default driver
van         delivery       6.0 m   0.10
truck       truck          11 m    0.07    slower (maxSpeed 25 m/s), keeps right
bus         bus            12 m    0.05    keeps right
motorbike   motorcycle     2.2 m   0.08    ``latAlignment arbitrary``: rides anywhere in its lane
==========  =============  ======  ======  =========================================================

``actor`` is a car for the injected behaviours (sitl.traffic.sumo_behaviours): quicker sideways
(``maxSpeedLat`` 2.5 m/s, so that a lane change of a weave takes ~1.5 s, not SUMO's default 1 m/s).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ACTOR_TYPE", "VTYPE_SHARES", "write_vtypes"]

VTYPE_SHARES = {"car": 0.70, "van": 0.10, "truck": 0.07, "bus": 0.05, "motorbike": 0.08}
ACTOR_TYPE = "actor"

_TYPES = {
    "car": 'vClass="passenger" length="4.5" maxSpeedLat="1.0" latAlignment="center"',
    "van": 'vClass="delivery" length="6.0" maxSpeedLat="1.0" latAlignment="center"',
    "truck": 'vClass="truck" length="11.0" maxSpeed="25" maxSpeedLat="0.8" latAlignment="right"',
    "bus": 'vClass="bus" length="12.0" maxSpeedLat="0.8" latAlignment="right"',
    "motorbike": 'vClass="motorcycle" length="2.2" width="0.8" maxSpeedLat="1.5" latAlignment="arbitrary"',
    ACTOR_TYPE: 'vClass="passenger" length="4.5" maxSpeedLat="2.5" latAlignment="center"',
}


def write_vtypes(path: str | Path) -> Path:
    """Write the vehicle types (``<additional>`` with one ``<vType>`` each) to ``path``."""
    lines = ["<additional>"]
    for vid, attrs in _TYPES.items():
        lines.append(f'    <vType id="{vid}" {attrs} speedFactor="normc(1,0.1,0.8,1.2)" lcSublane="1.0"/>')
    lines.append("</additional>")
    p = Path(path)
    p.write_text("\n".join(lines) + "\n")
    return p
