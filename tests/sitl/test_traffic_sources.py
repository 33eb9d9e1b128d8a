"""Truth representation and traffic sources: Traffic, truth CSV, trajectory CSV, SUMO FCD."""

from __future__ import annotations

import importlib.util
import io
import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from sitl.traffic.csv_source import read_traffic_csv
from sitl.traffic.scenarios import paper_route, weaving
from sitl.traffic.sumo_fcd import lane_changes, read_sumo_fcd
from sitl.traffic.truth import Traffic, Trajectory, read_truth_csv, write_truth_csv

DATA = Path(__file__).resolve().parent.parent / "data"
FCD = DATA / "sumo_fcd_small.xml"
ORIGIN = (51.35, -2.0, 120.0)


def _fixture_generator():
    spec = importlib.util.spec_from_file_location("make_sumo_fcd_small", DATA / "make_sumo_fcd_small.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------- truth


def _line(vid: str, t0: float, n: int, v=(10.0, 0.0), p0=(0.0, 0.0)) -> Trajectory:
    t = t0 + 0.5 * np.arange(n)
    pos = np.array(p0) + np.outer(t - t0, v)
    return Trajectory(vid, t, pos, np.tile(v, (n, 1)), np.zeros((n, 2)), np.full(n, "cruise", dtype=object))


def test_traffic_state_interpolates_every_present_vehicle():
    a = _line("a", 0.0, 21)  # 0..10 s
    b = _line("b", 4.0, 11, v=(0.0, -5.0), p0=(100.0, 50.0))  # 4..9 s
    tr = Traffic([a, b])
    st = tr.state_at(2.25)
    assert list(st.vehicle_ids) == ["a"]
    assert np.allclose(st.pos, [[22.5, 0.0]])
    st = tr.state_at(6.1)
    assert list(st.vehicle_ids) == ["a", "b"]
    assert np.allclose(st.pos, [[61.0, 0.0], [100.0, 50.0 - 5.0 * 2.1]])
    assert np.allclose(st.vel, [[10.0, 0.0], [0.0, -5.0]])
    assert st.positions_enu().shape == (2, 3)
    assert len(tr.state_at(20.0).vehicle_ids) == 0
    assert tr.t_start_s == 0.0 and tr.t_end_s == 10.0


def test_traffic_state_agrees_with_each_trajectory():
    tr = Traffic([paper_route(1), weaving(1)])
    for t in (3.3, 17.77, 41.2):
        st = tr.state_at(t)
        for k, vid in enumerate(st.vehicle_ids):
            p, v, a = tr[vid].state_at(np.array([t]))
            assert np.allclose(st.pos[k], p[0]) and np.allclose(st.vel[k], v[0])
            assert np.allclose(st.acc[k], a[0])


def test_trajectory_validation():
    with pytest.raises(ValueError, match="strictly increasing"):
        Trajectory("x", np.array([0.0, 1.0, 1.0]), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)),
                   np.full(3, "", dtype=object))
    with pytest.raises(ValueError, match="pos shape"):
        Trajectory("x", np.array([0.0, 1.0]), np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((2, 2)),
                   np.full(2, "", dtype=object))
    with pytest.raises(ValueError, match="vehicle_id='a'"):
        Traffic([_line("a", 0.0, 3), _line("a", 5.0, 3)])


def test_truth_csv_round_trip():
    src = Traffic([paper_route(2), weaving(2)])
    buf = io.StringIO()
    n = write_truth_csv(src, buf)
    assert n == sum(len(t) for t in src)
    text = buf.getvalue()
    assert text.splitlines()[0] == "vehicle_id,t,x,y,vx,vy,label"
    back = read_truth_csv(io.StringIO(text))
    assert set(back.vehicle_ids) == set(src.vehicle_ids)
    for tr in src:
        got = back[tr.vehicle_id]
        assert np.allclose(got.t_s, tr.t_s, atol=1e-3)
        assert np.allclose(got.pos, tr.pos, atol=1e-4) and np.allclose(got.vel, tr.vel, atol=1e-4)
        assert list(got.labels) == list(tr.labels)
    buf = io.StringIO()
    write_truth_csv(src, buf, include_acc=True)
    back = read_truth_csv(io.StringIO(buf.getvalue()))
    assert np.allclose(back["car"].acc, src["car"].acc, atol=1e-4)


# ---------------------------------------------------------------- CSV source

BAD_CSV = """vehicle_id,t,x,y
a,0.0,0.0,0.0
a,0.5,5.0,0.0
a,1.0,ten,0.0
a,1.5,15.0
,2.0,20.0,0.0
a,2.0,20.0,0.0
a,2.0,21.0,0.0
b,0.0,0.0,100.0
b,0.5,0.0,nan

b,1.0,0.0,90.0
# a comment
b,1.5,0.0,85.0
"""


def test_csv_refuses_bad_rows_with_line_numbers_and_keeps_the_rest():
    traffic, rep = read_traffic_csv(io.StringIO(BAD_CSV))
    lines = [ln for ln, _ in rep.refused]
    assert lines == [4, 5, 6, 8, 10]
    reasons = dict(rep.refused)
    assert "x='ten'" in reasons[4] and "fields" in reasons[5] and "vehicle_id is empty" in reasons[6]
    assert "repeats" in reasons[8] and "not finite" in reasons[10]
    assert rep.refused_count == 5 and rep.kept == 6 and rep.rows == 11
    a, b = traffic["a"], traffic["b"]
    assert np.allclose(a.t_s, [0.0, 0.5, 2.0]) and np.allclose(a.pos[:, 0], [0.0, 5.0, 20.0])
    assert np.allclose(a.vel[:, 0], 10.0)  # finite differences of uniform motion
    assert np.allclose(b.pos[:, 1], [100.0, 90.0, 85.0])


def test_csv_strict_raises_on_the_first_bad_row():
    with pytest.raises(ValueError, match="line 4: x='ten'"):
        read_traffic_csv(io.StringIO(BAD_CSV), strict=True)


@pytest.mark.parametrize("header,match", [("vehicle_id,x,y", "'t'"), ("vehicle_id,t,x", "x,y or lat,lon"),
                                          ("id,t,x,y", "'vehicle_id'")])
def test_csv_refuses_a_bad_header(header, match):
    with pytest.raises(ValueError, match=match):
        read_traffic_csv(io.StringIO(header + "\na,0,0,0\n"))


def test_csv_lat_lon_converted_about_the_origin():
    tr = paper_route(3).resampled(np.arange(0.0, 60.0, 1.0))
    lat, lon, _ = pymap3d.enu2geodetic(tr.pos[:, 0], tr.pos[:, 1], 0.0, *ORIGIN)
    rows = ["vehicle_id,t,lat,lon,speed_ignored"]
    rows += [f"car,{t:.1f},{la:.10f},{lo:.10f},1" for t, la, lo in zip(tr.t_s, lat, lon, strict=True)]
    rows.append("car,61.0,91.0,0.0,1")
    traffic, rep = read_traffic_csv(io.StringIO("\n".join(rows) + "\n"), origin=ORIGIN)
    assert rep.refused_count == 1 and "lat=91.0" in rep.refused[0][1]
    got = traffic["car"]
    assert np.allclose(got.pos, tr.pos, atol=1e-3)
    with pytest.raises(ValueError, match="origin"):
        read_traffic_csv(io.StringIO("\n".join(rows[:3]) + "\n"))


def test_csv_from_a_file_path(tmp_path):
    p = tmp_path / "tracks.csv"
    write_truth_csv(weaving(4), p)
    traffic, rep = read_traffic_csv(p)
    assert rep.refused_count == 0 and len(traffic["weaver"]) == len(weaving(4))


# ---------------------------------------------------------------- SUMO FCD


def test_fcd_fixture_is_what_its_generator_writes():
    assert FCD.read_text() == _fixture_generator().render()


def test_fcd_fixture_parses_into_trajectories_with_lanes():
    traffic, rep = read_sumo_fcd(FCD)
    assert rep.timesteps == 61 and rep.refused_count == 0 and rep.kept == rep.samples
    assert sorted(traffic.vehicle_ids) == ["veh0", "veh1", "veh2", "veh3"]
    v0 = traffic["veh0"]
    assert len(v0) == 61 and v0.t_s[-1] == 30.0
    assert lane_changes(v0) == [(9.0, "E0_0", "E0_1")]
    assert set(traffic["veh1"].labels) == {"S1_0", ":J1_0_0", "E1_0"}
    assert lane_changes(traffic["veh1"]) == []
    assert traffic["veh2"].t_start_s == 2.0 and traffic["veh3"].t_end_s == 12.0
    assert "veh3" not in traffic.state_at(20.0).vehicle_ids


def test_fcd_positions_and_velocities_match_the_truth_geometry():
    gen = _fixture_generator()
    traffic, _ = read_sumo_fcd(FCD, offset_xy=(1000.0, 700.0))
    for vid, fn in (("veh0", gen.veh0), ("veh1", gen.veh1), ("veh2", gen.veh2)):
        tr = traffic[vid]
        for k in range(0, len(tr), 5):
            x, y, ang, v, _, lane = fn(float(tr.t_s[k]))
            assert np.allclose(tr.pos[k], [x + 1000.0, y + 700.0], atol=0.006)
            assert tr.labels[k] == lane
            # angle clockwise from North: velocity = speed (sin angle, cos angle)
            a = math.radians(ang)
            assert np.allclose(tr.vel[k], [v * math.sin(a), v * math.cos(a)], atol=0.01)
    # the velocity from angle/speed agrees with the motion of the positions (through the turn too)
    v1 = traffic["veh1"]
    mid = 0.5 * (v1.vel[1:] + v1.vel[:-1])
    fd = np.diff(v1.pos, axis=0) / 0.5
    assert np.percentile(np.linalg.norm(fd - mid, axis=1), 95) < 0.3


def test_fcd_refuses_bad_samples_and_non_fcd_documents():
    xml = b"""<?xml version="1.0"?><fcd-export>
<timestep time="0.00"><vehicle id="a" x="0" y="0" angle="90" speed="10" lane="E_0"/>
<vehicle id="b" y="5" angle="90" speed="10" lane="E_0"/></timestep>
<timestep time="1.00"><vehicle id="a" x="10" y="0" angle="90" speed="10" lane="E_0"/>
<vehicle id="b" x="1" y="5" angle="north" speed="10" lane="E_0"/></timestep>
</fcd-export>"""
    traffic, rep = read_sumo_fcd(io.BytesIO(xml))
    assert rep.samples == 4 and rep.kept == 2 and rep.refused_count == 2
    assert rep.refused[0][:2] == (0.0, "b") and "'x' is missing" in rep.refused[0][2]
    assert "angle='north'" in rep.refused[1][2]
    assert list(traffic.vehicle_ids) == ["a"] and np.allclose(traffic["a"].vel, [[10.0, 0.0]] * 2)
    with pytest.raises(ValueError, match="timestep 0.0, vehicle 'b'"):
        read_sumo_fcd(io.BytesIO(xml), strict=True)
    with pytest.raises(ValueError, match="not an FCD export"):
        read_sumo_fcd(io.BytesIO(b"<net><edge/></net>"))
    with pytest.raises(ValueError, match="FCD XML"):
        read_sumo_fcd(io.BytesIO(b"<fcd-export><timestep time='0'>"))


def test_fcd_geo_output_converted_about_the_origin():
    x, y = 150.0, -40.0
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, *ORIGIN)
    xml = (f'<fcd-export><timestep time="0.00"><vehicle id="g" x="{lon:.9f}" y="{lat:.9f}" angle="0" '
           f'speed="0" lane="E_0"/></timestep></fcd-export>').encode()
    traffic, _ = read_sumo_fcd(io.BytesIO(xml), geo_origin=ORIGIN)
    assert np.allclose(traffic["g"].pos, [[x, y]], atol=1e-3)
