"""MAVSDK (the C++ library bundled in the ``mavsdk`` 4.x wheel, ``mavsdk.asyncio``) connects to an
emulated vehicle as a ground station and receives position, attitude and heading that agree with
the emulator's truth. ArduPilot over TCP (MAVSDK has to ask for the streams, as with a real
ArduPilot whose SRn_ rates are 0); PX4 over UDP to a MAVSDK listening like on PX4 SITL's 14540.
"""

from __future__ import annotations

import asyncio
import math
import socket

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio import Vehicle as MavsdkVehicle
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig

STEP_TIMEOUT_S = 10.0  # wall seconds for any one MAVSDK step
ORBIT = OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _first(gen, what: str):
    """First item of an async generator, or fail after STEP_TIMEOUT_S."""

    async def take():
        async for item in gen:
            return item

    try:
        return await asyncio.wait_for(take(), STEP_TIMEOUT_S)
    except TimeoutError:
        pytest.fail(f"MAVSDK: no {what} within {STEP_TIMEOUT_S} s")
    finally:
        await gen.aclose()


def _truth_match(v: Vehicle, lat: float, lon: float, alt: float, t_now: float):
    """The recent truth instant nearest the reported position: (time, distance m)."""
    enu = v.config.origin.geodetic_to_enu(lat, lon, alt)
    ts = np.arange(max(0.0, t_now - 5.0), t_now + 0.5, 0.001)
    d = np.linalg.norm(ORBIT.positions(ts) - enu, axis=1)
    k = int(np.argmin(d))
    return float(ts[k]), float(d[k])


async def _check_agrees_with_truth(v: Vehicle, telemetry: TelemetryAsync) -> None:
    pos = await _first(telemetry.subscribe_position(), "position")
    _, dist = _truth_match(v, pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m, v.clock.now_s())
    assert dist < 0.05, f"reported position is {dist:.3f} m off the flown orbit"
    assert pos.relative_altitude_m == pytest.approx(pos.absolute_altitude_m - v.home_geo[2], abs=0.01)
    assert pos.relative_altitude_m == pytest.approx(500.0, abs=0.5)

    euler = await _first(telemetry.subscribe_attitude_euler(), "attitude")
    pose = v.truth(euler.timestamp_us / 1e6)  # MAVSDK keeps ATTITUDE's time_boot_ms
    assert euler.roll_deg == pytest.approx(math.degrees(pose.roll_rad), abs=1e-3)
    assert euler.pitch_deg == pytest.approx(math.degrees(pose.pitch_rad), abs=1e-3)
    assert math.cos(math.radians(euler.yaw_deg) - pose.yaw_rad) == pytest.approx(1.0, abs=1e-8)
    assert euler.roll_deg == pytest.approx(-7.26, abs=0.01)  # left coordinated turn, atan(v^2 / g r)

    heading = await _first(telemetry.subscribe_heading(), "heading")
    t_now = v.clock.now_s()
    yaws = np.degrees([ORBIT.pose(t).yaw_rad for t in np.arange(max(0.0, t_now - 5.0), t_now + 0.5, 0.01)])
    err = np.min(np.abs((yaws - heading.heading_deg + 180.0) % 360.0 - 180.0))
    assert err < 0.02, f"heading {heading.heading_deg} deg is {err:.3f} deg from any recent true heading"

    vel = await _first(telemetry.subscribe_velocity_ned(), "velocity")
    assert math.hypot(vel.north_m_s, vel.east_m_s) == pytest.approx(25.0, abs=0.02)


async def _connect(url: str):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await asyncio.wait_for(mavsdk.add_any_connection(url), STEP_TIMEOUT_S)
    system = await mavsdk.first_autopilot(timeout_s=STEP_TIMEOUT_S)
    if system is None:
        mavsdk.destroy()
        pytest.fail(f"MAVSDK found no autopilot on {url}")
    return mavsdk, system


def test_mavsdk_ground_station_on_ardupilot_over_tcp():
    cfg = VehicleConfig(tcp_port=0, flavour="ardupilot", frame="fixed_wing")

    async def run(v: Vehicle):
        mavsdk, system = await _connect(f"tcpout://127.0.0.1:{v.tcp_port}")
        try:
            assert await system.autopilot_type() == Autopilot.ARDUPILOT
            assert await system.vehicle_type() == MavsdkVehicle.FIXED_WING
            assert await system.get_system_id() == v.sysid
            telemetry = TelemetryAsync(system)
            for setter in (telemetry.set_rate_position, telemetry.set_rate_attitude_euler,
                           telemetry.set_rate_velocity_ned):  # SET_MESSAGE_INTERVAL, as ArduPilot needs
                await asyncio.wait_for(setter(5.0), STEP_TIMEOUT_S)
            await _check_agrees_with_truth(v, telemetry)
            assert await _first(telemetry.subscribe_armed(), "armed") is True
        finally:
            mavsdk.destroy()

    with Vehicle(cfg, ORBIT, clock=SimClock(speedup=4.0)) as v:
        asyncio.run(run(v))
        assert v.stats["handler_errors"] == 0
        assert 511 in [c for _, c, _ in v.commands_log]  # MAVSDK's rate requests reached the vehicle


def test_mavsdk_ground_station_on_px4_over_udp():
    port = _free_udp_port()
    cfg = VehicleConfig(tcp_port=0, flavour="px4", frame="fixed_wing", udpout=f"127.0.0.1:{port}")

    async def run(v: Vehicle):
        mavsdk, system = await _connect(f"udpin://127.0.0.1:{port}")
        try:
            assert await system.autopilot_type() == Autopilot.PX4
            telemetry = TelemetryAsync(system)
            await _check_agrees_with_truth(v, telemetry)  # PX4 streams without being asked
            home = await _first(telemetry.subscribe_home(), "home")
            assert (home.latitude_deg, home.longitude_deg) == pytest.approx(v.home_geo[:2], abs=1e-7)
        finally:
            mavsdk.destroy()

    with Vehicle(cfg, ORBIT, clock=SimClock(speedup=4.0)) as v:
        asyncio.run(run(v))
        assert v.stats["handler_errors"] == 0
