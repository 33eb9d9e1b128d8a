"""sitl.clock (sim time, speed-up, every MAVLink stamp) and sitl.geodetic (ENU <-> WGS-84 origin)."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from sitl.clock import SimClock
from sitl.geodetic import GeodeticOrigin


class FakeWall:
    """A monotonic wall clock the test moves by hand."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_free_running_clock_scales_wall_time_by_speedup():
    wall = FakeWall()
    clock = SimClock(speedup=8.0, start_s=2.0, wall=wall, unix_at_boot_s=1.7e9)
    assert clock.now_s() == pytest.approx(2.0)
    wall.t += 1.5
    assert clock.now_s() == pytest.approx(2.0 + 8.0 * 1.5)
    assert clock.wall_s_until(2.0 + 8.0 * 1.5 + 4.0) == pytest.approx(0.5)
    assert clock.wall_s_until(0.0) == 0.0


def test_every_stamp_comes_from_sim_time():
    clock = SimClock(manual=True, unix_at_boot_s=1_700_000_000.0)
    clock.step(12.3456789)
    t = clock.now_s()
    assert t == pytest.approx(12.3456789)
    assert clock.time_boot_ms() == 12345
    assert clock.time_usec() == 12345679  # nearest microsecond
    assert clock.time_ns() == pytest.approx(12345678900, abs=2)
    assert clock.unix_usec() == 1_700_000_000_000_000 + 12345679
    # explicit times give the same mapping
    assert clock.time_boot_ms(1.0) == 1000 and clock.unix_usec(1.0) == 1_700_000_001_000_000
    # a time quantised to the millisecond is stamped with exactly that millisecond
    for k in (1, 999, 123457, 987654321):
        assert clock.time_boot_ms(SimClock.quantise_ms(k / 1000.0)) == k
        assert SimClock.quantise_ms(k / 1000.0 + 0.0009) == pytest.approx(k / 1000.0)


def test_time_boot_ms_wraps_like_uint32():
    clock = SimClock(manual=True, start_s=2**32 / 1000.0 + 5.0, unix_at_boot_s=0.0)
    assert clock.time_boot_ms() == 5000


def test_manual_clock_only_moves_when_stepped():
    clock = SimClock(manual=True)
    assert clock.now_s() == 0.0
    assert clock.wall_s_until(1.0) == math.inf
    clock.step(0.25)
    clock.set(1.0)
    assert clock.now_s() == 1.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"speedup": 0.0}, "speedup"), ({"speedup": float("nan")}, "speedup"),
     ({"start_s": -1.0}, "start_s"), ({"unix_at_boot_s": -5.0}, "unix_at_boot_s")],
)
def test_bad_clock_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SimClock(**kwargs)


def test_step_refuses_free_running_clock_and_backwards_time():
    with pytest.raises(ValueError, match="free-running"):
        SimClock().step(1.0)
    clock = SimClock(manual=True, start_s=5.0)
    with pytest.raises(ValueError, match="dt_s"):
        clock.step(-0.1)
    with pytest.raises(ValueError, match="dt_s"):
        clock.set(4.0)


def test_geodetic_origin_defaults_to_devizes_and_round_trips():
    origin = GeodeticOrigin()
    assert (origin.lat_deg, origin.lon_deg, origin.alt_m) == (51.35, -2.0, 120.0)
    rng = np.random.default_rng(7)
    for p in rng.uniform([-3000, -3000, 0], [3000, 3000, 900], size=(5, 3)):
        lat, lon, alt = origin.enu_to_geodetic(p)
        # independent check against pymap3d's forward conversion
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, 51.35, -2.0, 120.0)
        np.testing.assert_allclose([e, n, u], p, atol=1e-6)
        np.testing.assert_allclose(origin.geodetic_to_enu(lat, lon, alt), p, atol=1e-6)
    lat, lon, _ = origin.enu_to_geodetic(np.array([0.0, 1000.0, 0.0]))  # 1 km north
    assert lat - 51.35 == pytest.approx(1000.0 / 111_250.0, rel=5e-3) and lon == pytest.approx(-2.0)


@pytest.mark.parametrize(("field", "value"), [("lat_deg", 91.0), ("lon_deg", float("nan")), ("alt_m", 1e6)])
def test_bad_origin_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        GeodeticOrigin(**{field: value})
