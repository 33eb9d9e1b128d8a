"""payload.conversion with the ground model: the flat ground as a measurement, refusals, the config."""

from __future__ import annotations

import numpy as np
import pytest

from payload.config import ConfigError, OriginSection, SensorSection
from payload.conversion import detections_to_ground
from payload.maths.frames import NED_TO_ENU
from payload.maths.ground_constraint import spherical_to_ground_constrained
from payload.maths.measurement import enu_to_spherical
from payload.wire import DetectionBatch

UAV_POS = np.array([400.0, 700.0, 500.0])
TARGETS = np.array([[1000.0, 700.0, 0.0], [300.0, 200.0, 0.0]])


def _scan(noise_rng: np.random.Generator | None = None) -> DetectionBatch:
    r, az, el = enu_to_spherical(TARGETS - UAV_POS, NED_TO_ENU)
    if noise_rng is not None:
        r = r + 10.0 * noise_rng.standard_normal(2)
        az = az + 5e-3 * noise_rng.standard_normal(2)
        el = el + 5e-3 * noise_rng.standard_normal(2)
    n = len(r)
    return DetectionBatch(uav_id=1, t_s=3.0, range_m=r, azimuth_rad=az, elevation_rad=el,
                          sigma_range_m=np.full(n, 10.0), sigma_azimuth_rad=np.full(n, 5e-3),
                          sigma_elevation_rad=np.full(n, 5e-3))


def test_flat_ground_uses_the_height_below_the_sensor() -> None:
    b = _scan(np.random.default_rng(7))
    z, R = detections_to_ground(b, UAV_POS, NED_TO_ENU, "debiased", ground_z_enu=0.0, sigma_height_m=1.0)
    off, R2 = spherical_to_ground_constrained(b.range_m, b.azimuth_rad, b.elevation_rad, 10.0, 5e-3, 5e-3,
                                              500.0, 1.0, rotation_sensor_to_enu=NED_TO_ENU)
    np.testing.assert_allclose(z, UAV_POS[:2] + off)
    np.testing.assert_allclose(R, R2)
    z0, R0 = detections_to_ground(b, UAV_POS, NED_TO_ENU, "debiased")
    assert (np.trace(R, axis1=1, axis2=2) < np.trace(R0, axis1=1, axis2=2)).all()


def test_noise_free_detections_land_on_the_targets_either_way() -> None:
    b = _scan()
    for ground in (None, 0.0):
        z, _ = detections_to_ground(b, UAV_POS, NED_TO_ENU, "linearised", ground_z_enu=ground)
        np.testing.assert_allclose(z, TARGETS[:, :2], atol=1e-6)


def test_a_sensor_not_above_the_ground_is_refused() -> None:
    with pytest.raises(ValueError, match="not above the ground"):
        detections_to_ground(_scan(), UAV_POS, NED_TO_ENU, ground_z_enu=600.0)


def test_sensor_section_ground_fields() -> None:
    origin = OriginSection(lat_deg=51.0, lon_deg=-2.0, alt_m=120.0)
    assert SensorSection().ground_z_enu(origin) == 0.0
    assert SensorSection(ground_alt_m=150.0).ground_z_enu(origin) == pytest.approx(30.0)
    assert SensorSection(ground="none").ground_z_enu(origin) is None
    with pytest.raises(ConfigError, match="sensor.ground"):
        SensorSection(ground="hilly")
    with pytest.raises(ConfigError, match="sensor.sigma_height_m"):
        SensorSection(sigma_height_m=-1.0)
    with pytest.raises(ConfigError, match="sensor.ground_alt_m"):
        SensorSection(ground_alt_m=float("nan"))
