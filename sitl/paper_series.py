"""The paper's measurement series (Section 6.1, ERRATA point 12): the input of ``bench.table1``.

For each UAV of :func:`sitl.traffic.scenarios.uavs`, the range / azimuth / elevation of the one
vehicle of the ``paper`` scenario at its 2 Hz sample times, from an earth-stabilised sensor
(sensor frame == NED), every measurement taken (detection probability 1, no clutter), with the
UAV's positions at the same times. Noise per UAV is seeded by ``(seed, uav index)``; the
trajectory by ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.sensor_model import SensorNoise, add_noise, enu_to_sensor_spherical
from sitl.traffic.scenarios import UavSpec, paper_route, uavs
from sitl.traffic.truth import Trajectory


@dataclass(frozen=True)
class MeasurementSeries:
    """One UAV's measurements of one vehicle: ``t_s`` (K,), ``range_m``, ``azimuth_rad``,
    ``elevation_rad`` (K,) (sensor frame NED), ``uav_pos_enu`` (K, 3), and the ``noise`` sigmas."""

    uav: str
    t_s: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    uav_pos_enu: np.ndarray
    noise: SensorNoise

    def stacked(self) -> np.ndarray:
        """(K, 3) rows (range_m, azimuth_rad, elevation_rad)."""
        return np.column_stack([self.range_m, self.azimuth_rad, self.elevation_rad])


def measure(truth: Trajectory, uav: UavSpec, rng: np.random.Generator | None, ground_z_m: float = 0.0
            ) -> MeasurementSeries:
    """Measurements of ``truth`` at its sample times from ``uav`` (noise-free when ``rng`` is None)."""
    t = truth.t_s
    sensor = uav.flight.positions(t)
    tgt = np.column_stack([truth.pos, np.full(len(t), ground_z_m)])
    r, az, el = enu_to_sensor_spherical(tgt, sensor)
    if rng is not None:
        r, az, el = add_noise(r, az, el, uav.noise, rng)
    return MeasurementSeries(uav.name, t.copy(), r, az, el, sensor, uav.noise)


def paper_measurements(seed: int = 0, n_uavs: int = 2, truth: Trajectory | None = None,
                       noise: bool = True) -> tuple[Trajectory, list[MeasurementSeries]]:
    """The ``paper`` trajectory for ``seed`` (or ``truth``) and each UAV's measurement series of it."""
    tr = paper_route(seed) if truth is None else truth
    out = []
    for k, spec in enumerate(uavs(n_uavs)):
        rng = np.random.default_rng([int(seed), 7919, k]) if noise else None
        out.append(measure(tr, spec, rng))
    return tr, out
