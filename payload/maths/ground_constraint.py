"""A ground vehicle is on the ground: the detection's vertical coordinate as a measurement.

The paper's eq. 5 keeps the horizontal part of the converted detection, ``(x, y) = R cos(e) (sin a,
cos a)``, and drops the vertical one. But a ground vehicle's height is known to within the terrain's
and the vehicle's own: it sits ``h`` metres below the sensor, ``h`` the sensor's height above the
ground under the target. The converted detection's vertical coordinate ``z`` (n.b. correlated with the
horizontal ones through the range and elevation errors) is then a second, independent look at the
ground range, and conditioning the three-dimensional conversion on it shrinks the error ellipse along
the line of sight, where range noise dominates: at the paper's geometry (Section 6.1, ERRATA point 12;
500 m ground distance, 500 m and 800 m altitude) the major semi-axis falls from 7.5 m to 4.7 m (UAV1)
and from 5.8 m to 3.5 m (UAV2).

With the converted offset ``p`` (3,) and covariance ``C`` (3, 3) (:func:`payload.maths.measurement.
spherical_to_local`), the ground as a pseudo-measurement ``z_g = -h + w``, ``w ~ N(0, s_h^2)`` (terrain
error, the vehicle's height, the sensor's altitude error), the linear minimum-mean-square-error update
(a Kalman update of the 3D position by the height observation) is

    g  = C[:2, 2] / (C[2, 2] + s_h^2)
    xy = p[:2] + g (z_g - p[2])
    P  = C[:2, :2] - g C[2, :2]

(``s_h -> inf`` gives eq. 5's ``(p[:2], C[:2, :2])`` back; ``s_h = 0`` is the exact flat-ground constraint.)
It is first order in the conversion's error, as the converted-measurement covariance is.

References: D. Simon, "Kalman filtering with state constraints: a survey of linear and nonlinear
algorithms", IET Control Theory & Applications 4(8), 2010 (perfect and soft constraints as
pseudo-measurements); Y. Bar-Shalom, X. R. Li, T. Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, 2001, sec. 3.2 (the linear MMSE estimator).
"""

from __future__ import annotations

import numpy as np

from payload.maths.measurement import spherical_to_local

__all__ = ["DEFAULT_SIGMA_HEIGHT_M", "constrain_to_ground", "spherical_to_ground_constrained"]

DEFAULT_SIGMA_HEIGHT_M = 1.0
"""Standard deviation of the target's height below the sensor (m): flat-ground terrain error, the
vehicle's own height (the detector's point on a car is 0.5-1.5 m up), the UAV's altitude error."""


def constrain_to_ground(
    offset_enu: np.ndarray, cov_enu: np.ndarray, height_above_ground_m: np.ndarray | float,
    sigma_height_m: np.ndarray | float = DEFAULT_SIGMA_HEIGHT_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal offset and covariance of each detection given that its target is on the ground.

    Args:
        offset_enu: (n, 3) converted ENU offsets from the sensor to the target.
        cov_enu: (n, 3, 3) their covariances.
        height_above_ground_m: scalar or (n,) the sensor's height above the ground under the target
            (> 0: the sensor is above the ground).
        sigma_height_m: scalar or (n,) standard deviation of that height (>= 0).

    Returns:
        ``(offset_xy, cov_xy)``: (n, 2) and (n, 2, 2), the update of the module docstring.

    Raises:
        ValueError: a shape, a non-finite value, a height <= 0, a negative sigma, or a conditioning
            variance ``C[2, 2] + s_h^2`` that is not positive (names the argument and the reason).
    """
    p = np.asarray(offset_enu, dtype=float)
    C = np.asarray(cov_enu, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"offset_enu has shape {p.shape}: expected (n, 3)")
    n = p.shape[0]
    if C.shape != (n, 3, 3):
        raise ValueError(f"cov_enu has shape {C.shape}: expected ({n}, 3, 3)")
    if not (np.isfinite(p).all() and np.isfinite(C).all()):
        raise ValueError("offset_enu or cov_enu holds a non-finite value")
    h = _per_detection("height_above_ground_m", height_above_ground_m, n)
    if (h <= 0.0).any():
        k = int(np.argwhere(h <= 0.0)[0, 0])
        raise ValueError(f"height_above_ground_m[{k}]={float(h[k])}: the sensor must be above the ground")
    sh = _per_detection("sigma_height_m", sigma_height_m, n)
    if (sh < 0.0).any():
        k = int(np.argwhere(sh < 0.0)[0, 0])
        raise ValueError(f"sigma_height_m[{k}]={float(sh[k])}: a standard deviation must be >= 0")
    s = C[:, 2, 2] + sh**2
    if (s <= 0.0).any():
        k = int(np.argwhere(s <= 0.0)[0, 0])
        raise ValueError(f"detection {k}: vertical variance {float(C[k, 2, 2])} + sigma_height_m^2 "
                         "is not > 0")
    g = C[:, :2, 2] / s[:, None]  # (n, 2)
    xy = p[:, :2] + g * (-h - p[:, 2])[:, None]
    P = C[:, :2, :2] - g[:, :, None] * C[:, None, 2, :2]
    return xy, 0.5 * (P + np.swapaxes(P, -1, -2))


def spherical_to_ground_constrained(
    range_m: np.ndarray,
    azimuth_rad: np.ndarray,
    elevation_rad: np.ndarray,
    sigma_range_m: np.ndarray | float,
    sigma_azimuth_rad: np.ndarray | float,
    sigma_elevation_rad: np.ndarray | float,
    height_above_ground_m: np.ndarray | float,
    sigma_height_m: np.ndarray | float = DEFAULT_SIGMA_HEIGHT_M,
    rotation_sensor_to_enu: np.ndarray | None = None,
    method: str = "debiased",
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~payload.maths.measurement.spherical_to_ground` using the ground as a measurement too.

    The conversion (``method``, ``rotation_sensor_to_enu``) is that of
    :func:`~payload.maths.measurement.spherical_to_local`; then :func:`constrain_to_ground`.

    Returns:
        ``(offset_xy, cov)``: (n, 2) ENU horizontal offsets from the sensor and (n, 2, 2) covariances.
    """
    offset, cov = spherical_to_local(range_m, azimuth_rad, elevation_rad, sigma_range_m,
                                     sigma_azimuth_rad, sigma_elevation_rad, rotation_sensor_to_enu, method)
    return constrain_to_ground(offset, cov, height_above_ground_m, sigma_height_m)


def _per_detection(name: str, value, n: int) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        v = np.full(n, float(v))
    if v.shape != (n,):
        raise ValueError(f"{name} has shape {v.shape}: expected a scalar or ({n},)")
    if not np.isfinite(v).all():
        k = int(np.argwhere(~np.isfinite(v))[0, 0])
        raise ValueError(f"{name}[{k}]={float(v[k])}: not finite")
    return v
