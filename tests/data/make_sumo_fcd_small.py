"""Write tests/data/sumo_fcd_small.xml: a small, hand-made SUMO FCD file (no SUMO needed).

A plausible FCD export of a toy network (default lane width 3.2 m, right-hand traffic): edge E0
(x 0 -> 200 m eastwards, lanes E0_0 at y = -4.8 and E0_1 at y = -1.6), junction J1 at (200, 0),
edge E1 (x 200 -> 400 eastwards, same lanes) and edge S1 (northwards at x = 204.8 into J1). 30 s
at 0.5 s steps. Angles are degrees clockwise from North, as SUMO writes them.

- veh0: E0_0 at 13 m/s from x = 10; lane change to E0_1 between 8 s and 10 s (label switches at
  9 s), then E1_1 after the junction.
- veh1: S1_0 northwards at 10 m/s, brakes to 5 m/s, turns right (radius 9.6 m) through the
  internal lane :J1_0_0 onto E1_0, accelerates to 12 m/s.
- veh2: departs at 2 s on E0_0 at 10 m/s, stops at the light at x = 190 (23 s), waits, starts at 27 s.
- veh3: on E1_0 at 14 m/s from x = 220, arrives (leaves the simulation) after 12 s.

Run: python tests/data/make_sumo_fcd_small.py  (rewrites the file next to this script).
"""

from __future__ import annotations

import math
from pathlib import Path

DT = 0.5
T_END = 30.0
W = 3.2


def _quintic(tau: float) -> tuple[float, float]:
    tau = min(max(tau, 0.0), 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4


def _angle(vx: float, vy: float) -> float:
    return math.degrees(math.atan2(vx, vy)) % 360.0


def veh0(t: float):
    x = 10.0 + 13.0 * t
    f, df = _quintic((t - 8.0) / 2.0)
    y = -4.8 + W * f
    vy = W * df / 2.0 if 8.0 < t < 10.0 else 0.0
    edge, pos = ("E0", x) if x < 200.0 else ("E1", x - 200.0)
    lane = f"{edge}_{0 if (edge == 'E0' and t < 9.0) else 1}"
    return x, y, _angle(13.0, vy), math.hypot(13.0, vy), pos, lane


def _s_veh1(t: float) -> tuple[float, float]:
    """Arc length and speed: 10 m/s until 10 s, brake 2.5 m/s^2 to 5 m/s (12 s), 5 m/s through the turn,
    then +2 m/s^2 to 12 m/s."""
    if t <= 10.0:
        return 10.0 * t, 10.0
    if t <= 12.0:
        u = t - 10.0
        return 100.0 + 10.0 * u - 1.25 * u * u, 10.0 - 2.5 * u
    s12 = 115.0
    turn = 9.6 * math.pi / 2
    t_turn_end = 12.0 + (5.0 + turn) / 5.0  # 5 m of approach, then the arc, at 5 m/s
    if t <= t_turn_end:
        return s12 + 5.0 * (t - 12.0), 5.0
    u = t - t_turn_end
    s0 = s12 + 5.0 * (t_turn_end - 12.0)
    if u <= 3.5:
        return s0 + 5.0 * u + u * u, 5.0 + 2.0 * u
    return s0 + 5.0 * 3.5 + 3.5**2 + 12.0 * (u - 3.5), 12.0


def veh1(t: float):
    s, v = _s_veh1(t)
    y0 = -134.4  # start: 120 m of S1 before the arc
    approach = 120.0
    turn = 9.6 * math.pi / 2
    if s <= approach:
        return 204.8, y0 + s, 0.0, v, s + 30.0, "S1_0"
    if s <= approach + turn:
        phi = (s - approach) / 9.6  # swept angle, turning right about (214.4, -14.4)
        x = 214.4 - 9.6 * math.cos(phi)
        y = -14.4 + 9.6 * math.sin(phi)
        return x, y, math.degrees(phi), v, s - approach, ":J1_0_0"
    d = s - approach - turn
    return 214.4 + d, -4.8, 90.0, v, 14.4 + d, "E1_0"


def veh2(t: float):
    if t < 2.0:
        return None
    u = t - 2.0
    if u <= 17.0:
        x, v = 10.0 * u, 10.0
    elif u <= 21.0:
        w = u - 17.0
        x, v = 170.0 + 10.0 * w - 1.25 * w * w, 10.0 - 2.5 * w
    elif u <= 25.0:
        x, v = 190.0, 0.0
    else:
        w = u - 25.0
        x, v = 190.0 + w * w, 2.0 * w
    return x, -4.8, 90.0, v, x, "E0_0"


def veh3(t: float):
    if t > 12.0:
        return None
    x = 220.0 + 14.0 * t
    return x, -4.8, 90.0, 14.0, x - 200.0, "E1_0"


def render() -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           "<!-- hand-made FCD fixture written by tests/data/make_sumo_fcd_small.py (not a SUMO run) -->",
           '<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
           'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">']
    n = int(round(T_END / DT))
    for k in range(n + 1):
        t = k * DT
        out.append(f'    <timestep time="{t:.2f}">')
        for vid, fn in (("veh0", veh0), ("veh1", veh1), ("veh2", veh2), ("veh3", veh3)):
            rec = fn(t)
            if rec is None:
                continue
            x, y, ang, v, pos, lane = rec
            out.append(f'        <vehicle id="{vid}" x="{x:.2f}" y="{y:.2f}" angle="{ang:.2f}" '
                       f'type="DEFAULT_VEHTYPE" speed="{v:.2f}" pos="{pos:.2f}" lane="{lane}" slope="0.00"/>')
        out.append("    </timestep>")
    out.append("</fcd-export>")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    target = Path(__file__).with_name("sumo_fcd_small.xml")
    target.write_text(render())
    print(f"wrote {target}")
