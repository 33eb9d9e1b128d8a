"""Range / azimuth / elevation measurement generation (pure): the emulated sensor's maths.

Conventions (DESIGN.md, COMMON): the sensor frame is FRD-like, x boresight, y right, z down;
``azimuth = atan2(y_s, x_s)`` (clockwise from the boresight seen from above) and
``elevation = atan2(-z_s, hypot(x_s, y_s))`` (positive up, so a ground vehicle seen from a UAV
has a negative elevation). ``sensor_to_enu`` (3, 3) maps sensor-frame vectors to ENU; the
earth-stabilised sensor of the paper is the sensor frame == NED, :data:`NED_TO_ENU`, where the
line of sight in ENU is ``u = (cos el sin az, cos el cos az, sin el)`` and the ground-plane
target is paper eq. 5 mended (COMMON): ``x = x_uav + R cos el sin az, y = y_uav + R cos el cos az``.

Noise is additive Gaussian in (R, az, el) with a :class:`SensorNoise`; the paper's two sensors are
:data:`PAPER_NOISE` (Section 6.1, ERRATA point 12). Named sensor profiles (DESIGN.md, "Sensor profiles by
name"; ``groundwatch-sitl run --noise NAME``) are :data:`NOISE_PROFILES`, per UAV through
:func:`profile_noise`:

- ``paper``: :data:`PAPER_NOISE`, the paper's Section 6.1 sensors, one per UAV: UAV1 sigma_r 10 m,
  sigma_az = sigma_el 5 mrad; UAV2 sigma_r 10 m, sigma_az 7 mrad, sigma_el 3 mrad (UAVs beyond the
  second take UAV1's).
- ``eo-lrf``: :data:`EO_LRF_NOISE`, a current stabilised EO/IR gimbal with a laser range finder, the
  same for every UAV: sigma_r 1 m (a pulsed eye-safe LRF's range accuracy is of the order of a metre),
  sigma_az = sigma_el 0.5 mrad (line-of-sight accuracy of a stabilised, boresight-calibrated turret's
  angle readout). These are representative round figures fixed by DESIGN.md for the profile, not one
  product's data sheet.

A scan keeps targets inside the field of view and range, detects each with probability
``detection_probability``, and adds clutter: false detections uniform on the ground inside the field
of view (a Poisson number of them with a density per km^2 over the ground disc the range reaches).

Errors common to all of a UAV's detections that white noise does not model (the navigation position
error, the boresight bias) are sitl.sensor_bias's, applied by sitl.sensor_process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from payload.maths.frames import NED_TO_ENU  # (3, 3) NED -> ENU, its own inverse
from payload.maths.measurement import enu_to_spherical, spherical_to_enu

__all__ = ["EO_LRF_NOISE", "NED_TO_ENU", "NOISE_PROFILES", "NO_NOISE", "PAPER_NOISE", "Detections",
           "SensorModel", "SensorNoise", "add_noise", "profile_noise",
           "enu_to_sensor_spherical", "ground_position", "look_at_rotation", "rotation_body_to_ned", "scan",
           "sensor_spherical_to_enu", "sensor_to_enu_rotation", "wrap_angle"]


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of range (m), azimuth (rad) and elevation (rad)."""

    sigma_range_m: float
    sigma_azimuth_rad: float
    sigma_elevation_rad: float

    def __post_init__(self):
        for name in ("sigma_range_m", "sigma_azimuth_rad", "sigma_elevation_rad"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}={v!r}: must be finite and >= 0")

    def as_array(self) -> np.ndarray:
        """(sigma_r, sigma_az, sigma_el), (3,)."""
        return np.array([self.sigma_range_m, self.sigma_azimuth_rad, self.sigma_elevation_rad])


PAPER_NOISE = (SensorNoise(10.0, 5e-3, 5e-3), SensorNoise(10.0, 7e-3, 3e-3))  # UAV1, UAV2 (Section 6.1)
NO_NOISE = SensorNoise(0.0, 0.0, 0.0)
EO_LRF_NOISE = SensorNoise(1.0, 0.5e-3, 0.5e-3)  # stabilised EO/IR gimbal + laser range finder (DESIGN.md)

# Named sensor profiles: name -> the noise of UAV1, UAV2, ... (a UAV beyond the tuple takes the first).
NOISE_PROFILES: dict[str, tuple[SensorNoise, ...]] = {
    "paper": PAPER_NOISE,  # Section 6.1, per UAV
    "eo-lrf": (EO_LRF_NOISE,),  # the same for every UAV
}


def profile_noise(name: str, uav_index: int) -> SensorNoise:
    """The noise of the named profile (:data:`NOISE_PROFILES`) for UAV ``uav_index`` (0-based: UAV1 is 0);
    a UAV beyond the profile's list takes its first entry. ValueError names an unknown profile."""
    try:
        per_uav = NOISE_PROFILES[name]
    except (KeyError, TypeError):
        raise ValueError(f"noise={name!r}: unknown profile (known: {', '.join(NOISE_PROFILES)})") from None
    i = int(uav_index)
    if i < 0:
        raise ValueError(f"uav_index={uav_index!r}: must be >= 0")
    return per_uav[i] if i < len(per_uav) else per_uav[0]


# ---------------------------------------------------------------- rotations


def rotation_body_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Direction cosine matrix (3, 3) body -> NED of aerospace ZYX Euler angles,
    R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def sensor_to_enu_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Sensor -> ENU (3, 3) for a sensor whose attitude relative to NED is the ZYX triple given
    (the composition of vehicle and gimbal attitude is the caller's); (0, 0, 0) is earth-stabilised."""
    return NED_TO_ENU @ rotation_body_to_ned(roll_rad, pitch_rad, yaw_rad)


def look_at_rotation(sensor_pos_enu: np.ndarray, target_enu: np.ndarray) -> np.ndarray:
    """Sensor -> ENU (3, 3) with the boresight on ``target_enu`` and no roll (y horizontal, to the right).
    The target must not be straight below or above (the heading would be undefined)."""
    los = np.asarray(target_enu, dtype=float) - np.asarray(sensor_pos_enu, dtype=float)
    r = np.linalg.norm(los)
    horiz = math.hypot(los[0], los[1])
    if r == 0 or horiz < 1e-9 * r:
        raise ValueError("target_enu: must not coincide with the sensor or lie straight above/below it")
    yaw = math.atan2(los[0], los[1])  # clockwise from North
    pitch = math.atan2(los[2], horiz)  # nose up positive
    return sensor_to_enu_rotation(0.0, pitch, yaw)


# ---------------------------------------------------------------- geometry


def _sensor_rotation(sensor_to_enu: np.ndarray | None) -> np.ndarray:
    if sensor_to_enu is None:
        return NED_TO_ENU
    C = np.asarray(sensor_to_enu, dtype=float)
    if C.shape != (3, 3) or not np.allclose(C @ C.T, np.eye(3), atol=1e-9) or np.linalg.det(C) < 0:
        raise ValueError(f"sensor_to_enu shape={C.shape}: must be a (3, 3) proper rotation")
    return C


def enu_to_sensor_spherical(target_enu: np.ndarray, sensor_pos_enu: np.ndarray,
                            sensor_to_enu: np.ndarray | None = None
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Range (n,) m, azimuth (n,) rad in (-pi, pi], elevation (n,) rad of targets (n, 3) ENU seen from
    ``sensor_pos_enu`` ((3,) or (n, 3)) with the sensor -> ENU rotation (default earth-stabilised NED)."""
    tgt = np.atleast_2d(np.asarray(target_enu, dtype=float))
    if tgt.shape[-1] != 3:
        raise ValueError(f"target_enu shape={tgt.shape}: must be (n, 3)")
    d_enu = tgt - np.asarray(sensor_pos_enu, dtype=float)
    return enu_to_spherical(d_enu, _sensor_rotation(sensor_to_enu))  # payload's inverse of eq. 5


def sensor_spherical_to_enu(range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray,
                            sensor_pos_enu: np.ndarray,
                            sensor_to_enu: np.ndarray | None = None) -> np.ndarray:
    """Inverse of :func:`enu_to_sensor_spherical`: target positions (n, 3) ENU."""
    off = spherical_to_enu(np.atleast_1d(range_m), np.atleast_1d(azimuth_rad), np.atleast_1d(elevation_rad),
                           _sensor_rotation(sensor_to_enu))
    return np.asarray(sensor_pos_enu, dtype=float) + off


def ground_position(range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray,
                    sensor_pos_enu: np.ndarray) -> np.ndarray:
    """Paper eq. 5 mended (earth-stabilised): x = x_s + R cos el sin az, y = y_s + R cos el cos az, (n, 2)."""
    r, az, el = (np.asarray(x, dtype=float) for x in (range_m, azimuth_rad, elevation_rad))
    p = np.atleast_2d(np.asarray(sensor_pos_enu, dtype=float))
    return np.column_stack([p[:, 0] + r * np.cos(el) * np.sin(az), p[:, 1] + r * np.cos(el) * np.cos(az)])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2 * math.pi) - math.pi
    return np.where(w == -math.pi, math.pi, w)


def add_noise(range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray, noise: SensorNoise,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Additive Gaussian noise on (R, az, el), each (n,); azimuth re-wrapped, range kept >= 0."""
    n = np.shape(range_m)
    e = rng.standard_normal((3,) + n)
    r = np.abs(range_m + noise.sigma_range_m * e[0])
    az = wrap_angle(azimuth_rad + noise.sigma_azimuth_rad * e[1])
    el = elevation_rad + noise.sigma_elevation_rad * e[2]
    return r, az, el


# ---------------------------------------------------------------- scans


@dataclass(frozen=True)
class SensorModel:
    """A range/azimuth/elevation sensor: noise, detection probability, field of view about the boresight
    (azimuth and elevation limits, rad), range limits (m), clutter density (false detections per km^2
    of ground in the field of view, per scan), and the ground height the clutter lies on."""

    noise: SensorNoise = PAPER_NOISE[0]
    detection_probability: float = 1.0
    min_range_m: float = 0.0
    max_range_m: float = 5000.0
    azimuth_limits_rad: tuple[float, float] = (-math.pi, math.pi)
    elevation_limits_rad: tuple[float, float] = (-math.pi / 2, math.pi / 2)
    clutter_density_per_km2: float = 0.0
    ground_z_m: float = 0.0

    def __post_init__(self):
        pd = float(self.detection_probability)
        if not 0.0 <= pd <= 1.0:
            raise ValueError(f"detection_probability={pd!r}: must be in [0, 1]")
        if not (0.0 <= self.min_range_m < self.max_range_m):
            raise ValueError(f"min_range_m={self.min_range_m!r}, max_range_m={self.max_range_m!r}: "
                             "need 0 <= min < max")
        for name in ("azimuth_limits_rad", "elevation_limits_rad"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}={(lo, hi)!r}: need low < high")
        c = float(self.clutter_density_per_km2)
        if not math.isfinite(c) or c < 0:
            raise ValueError(f"clutter_density_per_km2={c!r}: must be finite and >= 0")
        if c > 0 and not math.isfinite(self.max_range_m):
            raise ValueError("max_range_m=inf: clutter needs a finite maximum range")

    def in_view(self, range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray) -> np.ndarray:
        """Mask (n,) of true positions inside the range limits and the field of view."""
        (alo, ahi), (elo, ehi) = self.azimuth_limits_rad, self.elevation_limits_rad
        return ((range_m >= self.min_range_m) & (range_m <= self.max_range_m) & (azimuth_rad >= alo)
                & (azimuth_rad <= ahi) & (elevation_rad >= elo) & (elevation_rad <= ehi))


@dataclass(frozen=True)
class Detections:
    """One scan's detections at ``t_s``: ``range_m``, ``azimuth_rad``, ``elevation_rad`` (n,) in the sensor
    frame, the ``noise`` they carry, the source ``vehicle_ids`` (n,) ("" for clutter), ``is_clutter``
    (n,) and the true target positions ``truth_enu`` (n, 3) (NaN for clutter). Order is shuffled."""

    t_s: float
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    noise: SensorNoise
    vehicle_ids: np.ndarray
    is_clutter: np.ndarray
    truth_enu: np.ndarray

    def __len__(self) -> int:
        return int(self.range_m.shape[0])


def _ground3(positions: np.ndarray, z_m: float) -> np.ndarray:
    p = np.asarray(positions, dtype=float).reshape(-1, np.shape(positions)[-1] if np.ndim(positions) else 1)
    if p.shape[1] == 2:
        return np.column_stack([p, np.full(len(p), z_m)])
    if p.shape[1] == 3:
        return p
    raise ValueError(f"positions shape={np.shape(positions)}: must be (n, 2) or (n, 3)")


def scan(t_s: float, vehicle_ids, positions: np.ndarray, sensor_pos_enu: np.ndarray, model: SensorModel,
         rng: np.random.Generator, sensor_to_enu: np.ndarray | None = None) -> Detections:
    """Detections of targets ``positions`` ((n, 2) on the ground at ``model.ground_z_m``, or (n, 3) ENU)
    with ids (n,) from a sensor at ``sensor_pos_enu`` (3,) with ``sensor_to_enu`` (3, 3) (default
    earth-stabilised). Random draws in a fixed order (detection, noise, clutter, shuffle) from ``rng``."""
    tgt = _ground3(positions, model.ground_z_m) if np.size(positions) else np.zeros((0, 3))
    ids = np.asarray(vehicle_ids, dtype=object).reshape(-1)
    if ids.shape[0] != tgt.shape[0]:
        raise ValueError(f"vehicle_ids length={ids.shape[0]}: must match positions ({tgt.shape[0]})")
    sp = np.asarray(sensor_pos_enu, dtype=float)
    if sp.shape != (3,):
        raise ValueError(f"sensor_pos_enu shape={sp.shape}: must be (3,)")
    C = _sensor_rotation(sensor_to_enu)
    r, az, el = enu_to_sensor_spherical(tgt, sp, C) if len(tgt) else (np.zeros(0),) * 3
    keep = model.in_view(r, az, el) & (rng.random(len(tgt)) < model.detection_probability)
    rn, azn, eln = add_noise(r[keep], az[keep], el[keep], model.noise, rng)
    cr, caz, cel, _ = _clutter(sp, C, model, rng)
    n_t, n_c = len(rn), len(cr)
    order = rng.permutation(n_t + n_c)
    truth = np.vstack([tgt[keep], np.full((n_c, 3), np.nan)])
    return Detections(
        t_s=float(t_s),
        range_m=np.concatenate([rn, cr])[order],
        azimuth_rad=np.concatenate([azn, caz])[order],
        elevation_rad=np.concatenate([eln, cel])[order],
        noise=model.noise,
        vehicle_ids=np.concatenate([ids[keep], np.full(n_c, "", dtype=object)])[order],
        is_clutter=np.concatenate([np.zeros(n_t, dtype=bool), np.ones(n_c, dtype=bool)])[order],
        truth_enu=truth[order],
    )


def _clutter(sensor_pos: np.ndarray, C: np.ndarray, model: SensorModel, rng: np.random.Generator):
    """Poisson(density x disc area) ground points uniform in the disc the maximum range reaches, kept
    where they are in view: a Poisson number uniform over the field of view's footprint."""
    empty = (np.zeros(0),) * 3 + (np.zeros((0, 3)),)
    if model.clutter_density_per_km2 <= 0:
        return empty
    h = sensor_pos[2] - model.ground_z_m
    if abs(h) >= model.max_range_m:
        return empty
    rho = math.sqrt(model.max_range_m**2 - h**2)
    n = int(rng.poisson(model.clutter_density_per_km2 * math.pi * rho**2 / 1e6))
    rad = rho * np.sqrt(rng.random(n))
    ang = 2 * math.pi * rng.random(n)
    pts = np.column_stack([sensor_pos[0] + rad * np.cos(ang), sensor_pos[1] + rad * np.sin(ang),
                           np.full(n, model.ground_z_m)])
    r, az, el = enu_to_sensor_spherical(pts, sensor_pos, C) if n else (np.zeros(0),) * 3
    ok = model.in_view(r, az, el)
    return r[ok], az[ok], el[ok], pts[ok]


def ground_error_covariances(rng: np.random.Generator, k: int, sigma_m: float,
                             orientation_rad: tuple[float, float] = (0.0, math.pi)) -> np.ndarray:
    """(k, 2, 2) ground-plane error covariances for detections given as positions (in-process tests and
    benchmarks that skip the spherical sensor): ellipses of axes ~1.2 sigma and ~0.7 sigma
    (uniform in [1, 1.4] and [0.5, 0.9] sigma), the major axis at a uniform angle in
    ``orientation_rad``; ``U diag(s1^2, s2^2) U^T``."""
    ang = rng.uniform(*orientation_rad, k)
    s1 = sigma_m * rng.uniform(1.0, 1.4, k)
    s2 = sigma_m * rng.uniform(0.5, 0.9, k)
    c, s = np.cos(ang), np.sin(ang)
    U = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    D = np.zeros((k, 2, 2))
    D[:, 0, 0], D[:, 1, 1] = s1**2, s2**2
    return U @ D @ np.swapaxes(U, 1, 2)
