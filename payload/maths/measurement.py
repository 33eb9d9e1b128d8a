"""Spherical sensor measurements to ground-plane positions with covariance (paper eq. 5-6, ERRATA point 6).

A detection is range ``r``, azimuth ``a`` and elevation ``e`` in the sensor frame (DESIGN.md:
x boresight, y right, z down; ``a = atan2(y, x)``, ``e = atan2(-z, hypot(x, y))``), so the
line-of-sight vector in the sensor frame is

    p_s = r (cos e cos a, cos e sin a, -sin e).

A rotation ``C`` (sensor -> ENU) takes it into the local frame, and the ground-plane measurement
of the Kalman tracker (eq. 4) is the horizontal part of that offset, ``(x, y) = A p_s`` with
``A = C[:2, :]``. For an earth-stabilised sensor (the paper's case) the sensor frame is NED,
``C = NED_TO_ENU``, and this is eq. 5 in the project's convention:
``x = r cos e sin a``, ``y = r cos e cos a`` (azimuth clockwise from North).

Because ``A`` is linear, both conversions work on ``p_s`` in the sensor frame, where the noise
is independent in ``r``, ``a``, ``e``, and map its mean and 3x3 covariance through ``A``:

- ``"linearised"``: ``p_s`` at the measured values and the first-order covariance
  ``J diag(sr^2, sa^2, se^2) J^T`` (J the Jacobian of p_s in (r, a, e)) -- the "r_ij" of eq. 6.
- ``"debiased"``: the multiplicatively unbiased conversion ``x_u = x_m / (la le)``,
  ``y_u = y_m / (la le)``, ``z_u = z_m / le`` with ``la = exp(-sa^2 / 2)``,
  ``le = exp(-se^2 / 2)`` (so that E[p_u | truth] = truth: E[cos(a + n)] = la cos a for
  n ~ N(0, sa^2)), and its consistent covariance: the mean square error
  E[(p_u - p)(p_u - p)^T | measurement], computed in closed form from the Gaussian moments
  E[cos^2], E[sin cos] (factors exp(-2 s^2)) with the truth distributed about the measurement.
  References: D. Lerro, Y. Bar-Shalom, "Tracking with debiased consistent converted
  measurements versus EKF", IEEE Trans. AES 29(3), 1993 (debiasing and the consistent
  covariance); L. Mo, X. Song, Y. Zhou, Z. Sun, Y. Bar-Shalom, "Unbiased converted measurements
  for tracking", IEEE Trans. AES 34(3), 1998 (the multiplicative form, 2D and 3D); Z. Duan,
  C. Han, X. R. Li, "Comments on 'Unbiased converted measurements for tracking'", IEEE Trans.
  AES 40(4), 2004 (the measurement-conditioned covariance used here).
"""

from __future__ import annotations

import numpy as np

from payload.maths.frames import NED_TO_ENU

__all__ = [
    "METHODS", "enu_to_spherical", "spherical_to_enu", "spherical_to_ground", "spherical_to_local",
    "spherical_to_sensor",
]

METHODS = ("debiased", "linearised")


def spherical_to_ground(
    range_m: np.ndarray,
    azimuth_rad: np.ndarray,
    elevation_rad: np.ndarray,
    sigma_range_m: np.ndarray | float,
    sigma_azimuth_rad: np.ndarray | float,
    sigma_elevation_rad: np.ndarray | float,
    rotation_sensor_to_enu: np.ndarray | None = None,
    method: str = "debiased",
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-plane ENU offset of each detection from its sensor, with its covariance (eq. 5-6).

    Args:
        range_m, azimuth_rad, elevation_rad: (n,) measured spherical coordinates in the sensor frame.
        sigma_range_m, sigma_azimuth_rad, sigma_elevation_rad: their standard deviations, scalars
            or (n,); zero is allowed (a noise-free coordinate).
        rotation_sensor_to_enu: (3, 3) or (n, 3, 3) sensor -> ENU rotations; None means an
            earth-stabilised sensor (sensor frame = NED), i.e. :data:`~payload.maths.frames.NED_TO_ENU`.
        method: ``"debiased"`` (default) or ``"linearised"`` (module docstring).

    Returns:
        ``(offset_xy, cov)``: (n, 2) ENU (East, North) offsets in metres and (n, 2, 2) covariances:
        the horizontal part of :func:`spherical_to_local` (the vertical coordinate dropped, as eq. 5
        does; :mod:`payload.maths.ground_constraint` uses it instead).

    Raises:
        ValueError: a shape, a non-finite value, range <= 0, a negative sigma, a rotation that is
            not orthonormal, or an unknown method (names the argument and the reason).
    """
    offset, cov = spherical_to_local(range_m, azimuth_rad, elevation_rad, sigma_range_m,
                                     sigma_azimuth_rad, sigma_elevation_rad, rotation_sensor_to_enu, method)
    return offset[:, :2], np.ascontiguousarray(cov[:, :2, :2])


def spherical_to_local(
    range_m: np.ndarray,
    azimuth_rad: np.ndarray,
    elevation_rad: np.ndarray,
    sigma_range_m: np.ndarray | float,
    sigma_azimuth_rad: np.ndarray | float,
    sigma_elevation_rad: np.ndarray | float,
    rotation_sensor_to_enu: np.ndarray | None = None,
    method: str = "debiased",
) -> tuple[np.ndarray, np.ndarray]:
    """Three-dimensional ENU offset of each detection from its sensor, with its covariance.

    The same conversions as :func:`spherical_to_ground` (module docstring), mapped through the whole
    rotation ``C`` rather than its horizontal rows: ``p = C p_s``, ``P = C cov_s C^T``.

    Returns:
        ``(offset_enu, cov)``: (n, 3) ENU offsets in metres and (n, 3, 3) symmetric covariances.

    Raises:
        ValueError: as :func:`spherical_to_ground`.
    """
    if method not in METHODS:
        raise ValueError(f"method={method!r}: expected one of {METHODS}")
    r, a, e = _spherical("range_m", range_m, "azimuth_rad", azimuth_rad, "elevation_rad", elevation_rad)
    n = r.shape[0]
    sr = _sigma("sigma_range_m", sigma_range_m, n)
    sa = _sigma("sigma_azimuth_rad", sigma_azimuth_rad, n)
    se = _sigma("sigma_elevation_rad", sigma_elevation_rad, n)
    C = _rotation(rotation_sensor_to_enu, n)  # (3, 3) or (n, 3, 3)

    ca, sa_, ce, se_ = np.cos(a), np.sin(a), np.cos(e), np.sin(e)
    if method == "linearised":
        mean_s = np.stack([r * ce * ca, r * ce * sa_, -r * se_], axis=-1)
        J = np.empty((n, 3, 3))  # columns d p_s / d (r, a, e)
        J[:, :, 0] = np.stack([ce * ca, ce * sa_, -se_], axis=-1)
        J[:, :, 1] = np.stack([-r * ce * sa_, r * ce * ca, np.zeros(n)], axis=-1)
        J[:, :, 2] = np.stack([-r * se_ * ca, -r * se_ * sa_, -r * ce], axis=-1)
        Js = J * np.stack([sr, sa, se], axis=-1)[:, None, :]
        cov_s = Js @ np.swapaxes(Js, -1, -2)
    else:
        mean_s, cov_s = _debiased_sensor(r, ca, sa_, ce, se_, sr, sa, se)

    offset = np.einsum("...ij,...j->...i", C, mean_s) if C.ndim == 3 else mean_s @ C.T
    cov = C @ cov_s @ np.swapaxes(C, -1, -2)
    return offset, 0.5 * (cov + np.swapaxes(cov, -1, -2))


def spherical_to_sensor(
    range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray
) -> np.ndarray:
    """Sensor-frame (FRD-like) vectors (n, 3) of (n,) range, azimuth, elevation (no noise model)."""
    r, a, e = _spherical("range_m", range_m, "azimuth_rad", azimuth_rad, "elevation_rad", elevation_rad)
    return r[:, None] * np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)], axis=-1)


def spherical_to_enu(
    range_m: np.ndarray,
    azimuth_rad: np.ndarray,
    elevation_rad: np.ndarray,
    rotation_sensor_to_enu: np.ndarray | None = None,
) -> np.ndarray:
    """ENU offsets (n, 3) of (n,) sensor-frame range, azimuth, elevation: ``C p_s`` (no noise model)."""
    p_s = spherical_to_sensor(range_m, azimuth_rad, elevation_rad)
    C = _rotation(rotation_sensor_to_enu, p_s.shape[0])
    return np.einsum("...ij,...j->...i", C, p_s) if C.ndim == 3 else p_s @ C.T


def enu_to_spherical(
    offset_enu: np.ndarray, rotation_sensor_to_enu: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact inverse of :func:`spherical_to_enu`: ENU offsets (n, 3) from the sensor to (range, az, el).

    Args:
        offset_enu: (n, 3) target minus sensor position, ENU metres.
        rotation_sensor_to_enu: (3, 3) or (n, 3, 3); None for an earth-stabilised sensor.

    Returns:
        ``(range_m, azimuth_rad, elevation_rad)``, each (n,), in the sensor frame; azimuth in
        (-pi, pi], elevation in [-pi/2, pi/2].
    """
    v = np.asarray(offset_enu, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"offset_enu has shape {v.shape}: expected (n, 3)")
    if not np.isfinite(v).all():
        raise ValueError("offset_enu holds a non-finite value")
    C = _rotation(rotation_sensor_to_enu, v.shape[0])
    p_s = np.einsum("...ji,...j->...i", C, v) if C.ndim == 3 else v @ C  # C^T v
    horizontal = np.hypot(p_s[:, 0], p_s[:, 1])
    return np.linalg.norm(p_s, axis=1), np.arctan2(p_s[:, 1], p_s[:, 0]), np.arctan2(-p_s[:, 2], horizontal)


# ----------------------------------------------------------------------------- internals


def _debiased_sensor(r, ca, sa_, ce, se_, sr, sa, se) -> tuple[np.ndarray, np.ndarray]:
    """Unbiased sensor-frame position (n, 3) and its measurement-conditioned MSE matrix (n, 3, 3)."""
    n = r.shape[0]
    la, le = np.exp(-0.5 * sa**2), np.exp(-0.5 * se**2)  # E[cos n] for n ~ N(0, s^2)
    la4, le4 = la**4, le**4  # exp(-2 s^2) = E[cos 2n]
    p_m = np.stack([r * ce * ca, r * ce * sa_, -r * se_], axis=-1)
    p_u = p_m / np.stack([la * le, la * le, le], axis=-1)
    # Truth about the measurement: r - n_r, a - n_a, e - n_e. First moments:
    mu = p_m * np.stack([la * le, la * le, le], axis=-1)
    # Second moments: E[r^2] = r^2 + sr^2, E[cos^2 a] = (1 + la4 cos 2a) / 2, ...
    rho = r**2 + sr**2
    cos2a, sin2a = ca * ca - sa_ * sa_, 2.0 * sa_ * ca
    cos2e, sin2e = ce * ce - se_ * se_, 2.0 * se_ * ce
    Ecc_a, Ess_a, Esc_a = 0.5 * (1 + la4 * cos2a), 0.5 * (1 - la4 * cos2a), 0.5 * la4 * sin2a
    Ecc_e, Ess_e, Esc_e = 0.5 * (1 + le4 * cos2e), 0.5 * (1 - le4 * cos2e), 0.5 * le4 * sin2e
    E = np.empty((n, 3, 3))
    E[:, 0, 0] = rho * Ecc_e * Ecc_a
    E[:, 1, 1] = rho * Ecc_e * Ess_a
    E[:, 2, 2] = rho * Ess_e
    E[:, 0, 1] = E[:, 1, 0] = rho * Ecc_e * Esc_a
    E[:, 0, 2] = E[:, 2, 0] = -rho * Esc_e * la * ca
    E[:, 1, 2] = E[:, 2, 1] = -rho * Esc_e * la * sa_
    cross = p_u[:, :, None] * mu[:, None, :]
    mse = E - cross - np.swapaxes(cross, -1, -2) + p_u[:, :, None] * p_u[:, None, :]
    return p_u, mse


def _spherical(*named) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays = []
    for name, value in zip(named[::2], named[1::2], strict=True):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 1:
            raise ValueError(f"{name} has shape {arr.shape}: expected (n,)")
        if not np.isfinite(arr).all():
            bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise ValueError(f"{name}[{bad}]={float(arr[bad])}: not finite")
        arrays.append(arr)
    r, a, e = arrays
    if not (r.shape == a.shape == e.shape):
        raise ValueError(f"range_m, azimuth_rad, elevation_rad have shapes {r.shape}, {a.shape}, {e.shape}: "
                         "expected the same (n,)")
    if (r <= 0.0).any():
        bad = int(np.argwhere(r <= 0.0)[0, 0])
        raise ValueError(f"range_m[{bad}]={float(r[bad])}: a range must be > 0")
    return r, a, e


def _sigma(name: str, value, n: int) -> np.ndarray:
    s = np.asarray(value, dtype=float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape != (n,):
        raise ValueError(f"{name} has shape {s.shape}: expected a scalar or ({n},)")
    bad = ~(np.isfinite(s) & (s >= 0.0))
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"{name}[{k}]={float(s[k])}: a standard deviation must be finite and >= 0")
    return s


def _rotation(C: np.ndarray | None, n: int) -> np.ndarray:
    if C is None:
        return NED_TO_ENU
    C = np.asarray(C, dtype=float)
    if C.shape != (3, 3) and C.shape != (n, 3, 3):
        raise ValueError(f"rotation_sensor_to_enu has shape {C.shape}: expected (3, 3) or ({n}, 3, 3)")
    if not np.isfinite(C).all():
        raise ValueError("rotation_sensor_to_enu holds a non-finite value")
    err = np.abs(C @ np.swapaxes(C, -1, -2) - np.eye(3)).max()
    if err > 1e-6:
        raise ValueError(f"rotation_sensor_to_enu is not orthonormal (|C C^T - I| = {err:.3g})")
    return C
