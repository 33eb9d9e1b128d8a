"""Detections to ground-plane measurements through the pose at the scan's time (paper eq. 5-6).

One scan (:class:`payload.wire.DetectionBatch`) has one time ``t_s``, hence one sensor pose: the
sensor position ``sensor_pos_enu`` (3,) and the rotation sensor -> ENU ``rotation_sensor_to_enu``
(3, 3) that :meth:`payload.pose_buffer.PoseBuffer.lookup` returns. Each detection's ENU ground
position is the sensor's horizontal position plus the horizontal part of its line-of-sight offset,
with that offset's covariance (:func:`payload.maths.measurement.spherical_to_ground`, debiased or
linearised), or, given the ground's height, the offset conditioned on the target being on the ground
(:func:`payload.maths.ground_constraint.spherical_to_ground_constrained`). Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from payload.maths.ground_constraint import DEFAULT_SIGMA_HEIGHT_M, spherical_to_ground_constrained
from payload.maths.measurement import spherical_to_ground
from payload.wire import DetectionBatch

__all__ = ["detections_to_ground"]


def detections_to_ground(
    batch: DetectionBatch,
    sensor_pos_enu: np.ndarray,
    rotation_sensor_to_enu: np.ndarray,
    method: str = "debiased",
    ground_z_enu: float | None = None,
    sigma_height_m: float = DEFAULT_SIGMA_HEIGHT_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane measurements ``z`` (n, 2) ENU m and covariances ``R`` (n, 2, 2) of one scan.

    Args:
        batch: the scan (validated by payload.wire: finite, ranges > 0, sigmas > 0).
        sensor_pos_enu: (3,) sensor position at ``batch.t_s``, ENU m.
        rotation_sensor_to_enu: (3, 3) sensor -> ENU at ``batch.t_s``.
        method: ``"debiased"`` or ``"linearised"`` (payload.maths.measurement.METHODS).
        ground_z_enu: the (flat) ground's ENU height under the targets; None drops the vertical
            coordinate (eq. 5).
        sigma_height_m: standard deviation of the targets' height below the sensor.

    Raises:
        ValueError: a pose that is not finite or of the wrong shape, or a sensor not above the ground
            (names it).
    """
    p = np.asarray(sensor_pos_enu, dtype=float)
    C = np.asarray(rotation_sensor_to_enu, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"sensor_pos_enu={p.tolist()}: must be (3,) finite ENU metres")
    if C.shape != (3, 3) or not np.isfinite(C).all():
        raise ValueError(f"rotation_sensor_to_enu has shape {C.shape}: must be a finite (3, 3) rotation")
    if len(batch) == 0:
        return np.empty((0, 2)), np.empty((0, 2, 2))
    spherical = (batch.range_m, batch.azimuth_rad, batch.elevation_rad,
                 batch.sigma_range_m, batch.sigma_azimuth_rad, batch.sigma_elevation_rad)
    if ground_z_enu is None:
        offset, R = spherical_to_ground(*spherical, rotation_sensor_to_enu=C, method=method)
    else:
        height = float(p[2] - ground_z_enu)
        if height <= 0.0:
            raise ValueError(f"sensor at z={p[2]:.1f} m is not above the ground at z={ground_z_enu:.1f} m "
                             "(ENU): check [sensor] ground_alt_m and [origin] alt_m")
        offset, R = spherical_to_ground_constrained(*spherical, height, sigma_height_m,
                                                    rotation_sensor_to_enu=C, method=method)
    return p[:2] + offset, R
