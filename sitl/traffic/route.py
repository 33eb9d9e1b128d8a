"""Road paths, speed profiles and lateral manoeuvres: the kinematics the scenario generator composes.

Pure and vectorised. A :class:`Path` is a chain of straight segments and circular arcs
parametrised by arc length ``s`` (headings are mathematical angles, counter-clockwise from
East; curvature ``kappa`` is signed, positive to the left). :func:`polyline_commands` rounds the
corners of a polyline into arcs (fillets) and makes U-turns where the polyline reverses.

:func:`speed_profile` is the classic two-pass profile on an ``s`` grid (forward pass with the
acceleration limit, backward pass with the braking limit, ``v^2`` linear in ``s`` within a cell;
curves limited by ``v^2 |kappa| <= a_lat``; stops as zero-speed points with a dwell), mapped to
time exactly (``dt = 2 ds / (v_i + v_i+1)`` is exact for constant acceleration) and smoothed in
time with a Gaussian kernel so that the acceleration is continuous (smoothing never raises a
bound on the derivative). :func:`compose` adds a lateral offset ``d(t)`` (lane changes as
minimum-jerk quintics, Flash & Hogan 1985) along the path normal with exact derivatives::

    pos = p(s) + d N
    vel = v (1 - kappa d) T + d' N
    acc = [a (1 - kappa d) - 2 v kappa d'] T + [v^2 kappa (1 - kappa d) + d''] N
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sitl.traffic.truth import Event, Trajectory

STOP_SPEED_MPS = 0.3  # below this a sample is labelled "stop"
ACCEL_LABEL_MPS2 = 0.3  # |tangential acceleration| above this is "accelerate"/"decelerate"


# ---------------------------------------------------------------- path geometry


@dataclass(frozen=True)
class Path:
    """Segments ``j``: start arc length ``s0[j]`` ((m+1,) with the total length last), start point
    ``p0[j]`` (m, 2), start heading ``h0[j]`` (m,) rad from East, signed curvature ``kappa[j]`` (m,),
    and a label ``kind[j]`` ("straight", "turn_left", "turn_right", "u_turn", "curve")."""

    s0: np.ndarray
    p0: np.ndarray
    h0: np.ndarray
    kappa: np.ndarray
    kind: tuple[str, ...]

    @property
    def length_m(self) -> float:
        return float(self.s0[-1])

    def segment_index(self, s: np.ndarray) -> np.ndarray:
        """Index of the segment holding each arc length (n,)."""
        j = np.searchsorted(self.s0, np.asarray(s, dtype=float), side="right") - 1
        return np.clip(j, 0, len(self.h0) - 1)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 2), heading (n,) and curvature (n,) at arc lengths ``s`` (n,) in [0, length]."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        j = self.segment_index(s)
        u = s - self.s0[j]
        h0, k = self.h0[j], self.kappa[j]
        delta = k * u
        small = np.abs(delta) < 1e-9
        dsafe = np.where(small, 1.0, delta)
        # chord factors: (sin(h0+D) - sin h0)/D and -(cos(h0+D) - cos h0)/D -> (cos h0, sin h0) as D -> 0
        fx = np.where(small, np.cos(h0 + delta / 2), (np.sin(h0 + delta) - np.sin(h0)) / dsafe)
        fy = np.where(small, np.sin(h0 + delta / 2), -(np.cos(h0 + delta) - np.cos(h0)) / dsafe)
        pos = self.p0[j] + u[:, None] * np.column_stack([fx, fy])
        return pos, h0 + delta, k


class PathBuilder:
    """Turtle construction of a :class:`Path`: ``straight(length)`` and ``arc(radius, sweep)``
    (sweep > 0 turns left)."""

    def __init__(self, start_xy: Sequence[float], heading_rad: float):
        self._p = np.array(start_xy, dtype=float)
        self._h = float(heading_rad)
        self._s = 0.0
        self._segs: list[tuple[float, np.ndarray, float, float, str]] = []

    @property
    def position(self) -> np.ndarray:
        return self._p.copy()

    @property
    def heading_rad(self) -> float:
        return self._h

    @property
    def s_m(self) -> float:
        return self._s

    def straight(self, length_m: float, kind: str = "straight") -> PathBuilder:
        if length_m < -1e-9:
            raise ValueError(f"length_m={length_m!r}: a straight must not be negative")
        if length_m <= 1e-9:
            return self
        last = self._segs[-1] if self._segs else None
        if last is None or last[3] != 0.0 or last[2] != self._h or last[4] != kind:
            self._segs.append((self._s, self._p.copy(), self._h, 0.0, kind))
        # else: the previous straight simply goes on (same heading)
        self._p = self._p + length_m * np.array([math.cos(self._h), math.sin(self._h)])
        self._s += length_m
        return self

    def arc(self, radius_m: float, sweep_rad: float, kind: str | None = None) -> PathBuilder:
        if radius_m <= 0:
            raise ValueError(f"radius_m={radius_m!r}: must be > 0")
        if abs(sweep_rad) < 1e-12:
            return self
        k = math.copysign(1.0 / radius_m, sweep_rad)
        if kind is None:
            kind = "u_turn" if abs(sweep_rad) > 2.6 else ("turn_left" if sweep_rad > 0 else "turn_right")
        self._segs.append((self._s, self._p.copy(), self._h, k, kind))
        h1 = self._h + sweep_rad
        self._p = self._p + np.array([(math.sin(h1) - math.sin(self._h)) / k,
                                      -(math.cos(h1) - math.cos(self._h)) / k])
        self._h = h1
        self._s += abs(sweep_rad) * radius_m
        return self

    def build(self) -> Path:
        if not self._segs:
            raise ValueError("path: has no segment (total length 0)")
        s0 = np.array([sg[0] for sg in self._segs] + [self._s])
        segs = self._segs
        return Path(s0=s0, p0=np.array([sg[1] for sg in segs]), h0=np.array([sg[2] for sg in segs]),
                    kappa=np.array([sg[3] for sg in segs]), kind=tuple(sg[4] for sg in segs))


@dataclass(frozen=True)
class PolylinePath:
    """A filleted polyline: the ``path`` and, per interior vertex (m-2,), the arc length where the
    vehicle reaches it (``s_vertex``: start of the corner arc, or the vertex for straight-through),
    its turn angle ``turn_rad`` (left > 0; +-pi a U-turn), and per leg (m-1,) ``s_leg_start``."""

    path: Path
    s_vertex: np.ndarray
    turn_rad: np.ndarray
    s_leg_start: np.ndarray


def offset_polyline(points: np.ndarray, offset_m: float) -> np.ndarray:
    """Polyline (m, 2) shifted by ``offset_m`` to the LEFT of its direction (negative: right), with
    mitred corners (p + d (n_in + n_out) / (1 + n_in . n_out)). Reversals are not allowed."""
    p = np.asarray(points, dtype=float)
    d = np.diff(p, axis=0)
    u = d / np.linalg.norm(d, axis=1)[:, None]
    n = np.column_stack([-u[:, 1], u[:, 0]])  # left normals (m-1, 2)
    out = p.copy()
    out[0] += offset_m * n[0]
    out[-1] += offset_m * n[-1]
    if len(p) > 2:
        n_in, n_out = n[:-1], n[1:]
        den = 1.0 + np.sum(n_in * n_out, axis=1)
        if np.any(den < 1e-6):
            raise ValueError("points: a reversal cannot be offset (use a U-turn instead)")
        out[1:-1] += offset_m * (n_in + n_out) / den[:, None]
    return out


def polyline_path(points: np.ndarray, radius_m: float | np.ndarray,
                  uturn_radius_m: float = 6.0) -> PolylinePath:
    """Round each corner of ``points`` (m, 2) with an arc of ``radius_m`` (scalar or per interior
    vertex (m-2,)); a reversal (turn of +-180 deg) becomes a left U-turn semicircle of
    ``uturn_radius_m`` starting at the vertex (the rest of the route shifts left by 2 r).
    Raises ValueError when a leg is too short for its corners."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"points shape={p.shape}: must be (m, 2) with m >= 2")
    d = np.diff(p, axis=0)
    length = np.linalg.norm(d, axis=1)
    if np.any(length < 1e-6):
        raise ValueError(f"points: leg {int(np.argmin(length))} has zero length")
    hd = np.arctan2(d[:, 1], d[:, 0])
    turn = np.angle(np.exp(1j * (hd[1:] - hd[:-1])))  # (m-2,) in (-pi, pi]
    radii = np.asarray(radius_m, dtype=float)
    if radii.ndim > 0 and radii.shape != turn.shape:
        raise ValueError(f"radius_m shape={radii.shape}: must be a scalar or ({turn.size},), one per corner")
    radii = np.broadcast_to(radii, turn.shape)
    uturn = np.abs(np.abs(turn) - math.pi) < 1e-6
    straight = np.abs(turn) < 1e-6
    tangent = np.where(uturn | straight, 0.0, radii * np.tan(np.abs(turn) / 2))
    cut_start = np.concatenate([[0.0], tangent])
    cut_end = np.concatenate([tangent, [0.0]])
    legs = length - cut_start - cut_end
    if np.any(legs < -1e-6):
        j = int(np.argmin(legs))
        raise ValueError(f"points: leg {j} of {length[j]:.1f} m is too short for its corner radii")
    b = PathBuilder(p[0], hd[0])
    s_vertex = np.zeros(len(turn))
    s_leg = np.zeros(len(legs))
    for j in range(len(legs)):
        s_leg[j] = b.s_m
        b.straight(max(legs[j], 0.0))
        if j < len(turn):
            s_vertex[j] = b.s_m
            if uturn[j]:
                b.arc(uturn_radius_m, math.pi, kind="u_turn")
            elif not straight[j]:
                b.arc(float(radii[j]), float(turn[j]))
    return PolylinePath(path=b.build(), s_vertex=s_vertex, turn_rad=np.where(uturn, math.pi, turn),
                        s_leg_start=s_leg)


# ---------------------------------------------------------------- speed profile


@dataclass(frozen=True)
class Stop:
    """Stop at arc length ``s_m`` for ``dwell_s`` seconds (a red light, a give-way)."""

    s_m: float
    dwell_s: float


@dataclass(frozen=True)
class Motion:
    """Longitudinal motion on a uniform time grid ``t_s`` (n,): arc length ``s`` (n,), speed ``v``
    (n,), tangential acceleration ``a`` (n,) with ``v = ds/dt`` and ``a = dv/dt``."""

    t_s: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray


def _gaussian_smooth(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    if sigma_samples <= 0.0:
        return x
    half = int(math.ceil(3 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    k /= k.sum()
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.convolve(padded, k, mode="valid")


def speed_profile(path: Path, cruise_mps: float | np.ndarray, duration_s: float, *,
                  stops: Sequence[Stop] = (), s_cruise_breaks: np.ndarray | None = None,
                  accel_mps2: float = 2.0, brake_mps2: float = 3.0, lateral_mps2: float = 3.0,
                  v_start_mps: float | None = None, dt_s: float = 0.05, ds_m: float = 0.5,
                  smooth_sigma_s: float = 0.5) -> Motion:
    """Speed along ``path`` under limits, as a :class:`Motion` on ``[0, duration_s]`` (step ``dt_s``).

    ``cruise_mps`` is one speed or one per interval of ``s_cruise_breaks`` (k,) -> (k,) speeds
    (interval i starts at ``s_cruise_breaks[i]``). The vehicle starts at ``v_start_mps`` (default:
    the first cruise speed, reduced if braking for what follows needs it), stops at each ``Stop``
    for its dwell and comes to rest at the path's end, where it stays.
    """
    L = path.length_m
    grid = np.concatenate([np.arange(0.0, L, ds_m), [L]])
    # knots at every segment start (curvature changes) and stop point, so the limits hold exactly
    knots = np.concatenate([path.s0[1:-1], np.clip([st.s_m for st in stops], 0.0, L)])
    if knots.size:
        grid = np.insert(grid, np.searchsorted(grid, knots), knots)
        grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]
    cruise = np.atleast_1d(np.asarray(cruise_mps, dtype=float))
    if s_cruise_breaks is None:
        vmax = np.full(grid.shape, cruise[0])
    else:
        idx = np.searchsorted(np.asarray(s_cruise_breaks), grid, side="right") - 1
        idx = np.clip(idx, 0, len(cruise) - 1)
        vmax = cruise[idx]
    k = np.abs(path.kappa[path.segment_index(grid)])
    # points exactly on an arc boundary also take the arc's limit (the arc starts there)
    k_left = np.abs(path.kappa[path.segment_index(np.maximum(grid - 1e-6, 0.0))])
    k = np.maximum(k, k_left)
    v2 = np.minimum(vmax**2, np.where(k > 0, lateral_mps2 / np.where(k > 0, k, 1.0), np.inf))
    stop_idx = np.searchsorted(grid, [st.s_m for st in stops]) if stops else np.zeros(0, dtype=int)
    v2[stop_idx] = 0.0
    v2[-1] = 0.0
    v0 = cruise[0] if v_start_mps is None else float(v_start_mps)
    v2[0] = min(v2[0], v0**2)
    # forward pass (acceleration), backward pass (braking): v2 - 2 a s is a running minimum
    v2 = np.minimum.accumulate(v2 - 2 * accel_mps2 * grid) + 2 * accel_mps2 * grid
    v2 = (np.minimum.accumulate((v2 + 2 * brake_mps2 * grid)[::-1])[::-1]) - 2 * brake_mps2 * grid
    v = np.sqrt(np.maximum(v2, 0.0))
    vsum = v[:-1] + v[1:]
    dt_cell = np.where(vsum > 1e-9, 2 * np.diff(grid) / np.where(vsum > 1e-9, vsum, 1.0), 0.0)
    t_grid = np.concatenate([[0.0], np.cumsum(dt_cell)])
    if stops:  # dwell: hold the stop point for dwell_s (duplicate knot)
        dwell = np.zeros(len(grid))
        for i, st in zip(stop_idx, stops, strict=True):
            dwell[i] += st.dwell_s
        shift = np.cumsum(dwell)
        t_after = t_grid + shift
        t_before = t_grid + shift - dwell
        t_knots = np.ravel(np.column_stack([t_before, t_after]))
        v_knots = np.repeat(v, 2)
        keep = np.ones(len(t_knots), dtype=bool)
        keep[1::2] = dwell > 0
        t_knots, v_knots = t_knots[keep], v_knots[keep]
    else:
        t_knots, v_knots = t_grid, v
    # drop repeated knot times (cells of zero duration)
    good = np.concatenate([[True], np.diff(t_knots) > 1e-12])
    t_knots, v_knots = t_knots[good], v_knots[good]
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    vt = np.interp(t, t_knots, v_knots, right=0.0)  # v is linear in t within a constant-acceleration cell
    vt = _gaussian_smooth(vt, smooth_sigma_s / dt_s)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (vt[1:] + vt[:-1]) * dt_s)])
    # the smoothed profile may over-run the end by a fraction of a metre: park at the end
    over = s >= L
    if np.any(over):
        first = int(np.argmax(over))
        s[first:] = L
        vt[first:] = 0.0
    a = np.gradient(vt, dt_s, edge_order=2) if n > 2 else np.zeros(n)
    return Motion(t_s=t, s=s, v=vt, a=a)


def constant_speed_motion(duration_s: float, speed_mps: float, dt_s: float = 0.05,
                          wobble_mps: float = 0.0, wobble_period_s: float = 20.0,
                          wobble_phase_rad: float = 0.0) -> Motion:
    """``v(t) = v0 + A sin(2 pi t / P + phi)`` with exact ``s(t)`` and ``a(t)`` (a gently varying cruise)."""
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    w = 2 * math.pi / wobble_period_s
    v = speed_mps + wobble_mps * np.sin(w * t + wobble_phase_rad)
    s = speed_mps * t - wobble_mps / w * (np.cos(w * t + wobble_phase_rad) - math.cos(wobble_phase_rad))
    a = wobble_mps * w * np.cos(w * t + wobble_phase_rad)
    return Motion(t_s=t, s=s, v=v, a=a)


# ---------------------------------------------------------------- lateral manoeuvres


@dataclass(frozen=True)
class LaneChange:
    """A lateral move of ``offset_m`` (left > 0) starting at ``t_start_s``, lasting ``duration_s``
    (minimum-jerk quintic 10 tau^3 - 15 tau^4 + 6 tau^5, peak lateral acceleration
    5.77 |offset| / duration^2)."""

    t_start_s: float
    duration_s: float
    offset_m: float

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    @property
    def label(self) -> str:
        return "lane_change_left" if self.offset_m > 0 else "lane_change_right"


def lateral_offset(t_s: np.ndarray, changes: Sequence[LaneChange], base_m: float = 0.0):
    """Lateral offset ``d``, ``d'``, ``d''`` (each (n,)) at times (n,) from a sequence of lane changes."""
    t = np.asarray(t_s, dtype=float)
    d = np.full(t.shape, float(base_m))
    d1 = np.zeros(t.shape)
    d2 = np.zeros(t.shape)
    ordered = np.all(np.diff(t) >= 0) if t.ndim == 1 else False
    for lc in changes:
        T = lc.duration_s
        if ordered:  # only the samples inside the change need the polynomial
            i0, i1 = np.searchsorted(t, [lc.t_start_s, lc.t_end_s], side="right")
            d[i1:] += lc.offset_m
            sl = slice(i0, i1)
        else:
            sl = slice(None)
        ts = t[sl]
        tau = np.clip((ts - lc.t_start_s) / T, 0.0, 1.0)
        inside = (ts > lc.t_start_s) & (ts < lc.t_end_s)
        d[sl] += lc.offset_m * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        d1[sl] += np.where(inside, lc.offset_m / T * (30 * tau**2 - 60 * tau**3 + 30 * tau**4), 0.0)
        d2[sl] += np.where(inside, lc.offset_m / T**2 * (60 * tau - 180 * tau**2 + 120 * tau**3), 0.0)
    return d, d1, d2


# ---------------------------------------------------------------- composition


def compose(vehicle_id: str, path: Path, motion: Motion, sample_t_s: np.ndarray, *,
            changes: Sequence[LaneChange] = (), base_offset_m: float = 0.0, t_offset_s: float = 0.0,
            episodes: Sequence[tuple[str, float, float]] = ()) -> Trajectory:
    """The truth :class:`Trajectory` at ``sample_t_s`` (K,) (times of ``motion``'s grid, relative to the
    motion's start; the trajectory's times are shifted by ``t_offset_s``).

    Labels by priority: the path segment's turn kind (turn_left/right, u_turn) > an episode name
    (``episodes``: (name, t0, t1) relative times, e.g. "weave") over samples not in a lane change >
    the lane change's label > "stop" (v < 0.3 m/s) > "accelerate"/"decelerate" (|a| > 0.3 m/s^2) > "cruise".
    """
    ts = np.asarray(sample_t_s, dtype=float)
    idx = np.rint(ts / (motion.t_s[1] - motion.t_s[0])).astype(int)
    if np.any(idx < 0) or np.any(idx >= len(motion.t_s)) or np.any(np.abs(motion.t_s[idx] - ts) > 1e-6):
        raise ValueError("sample_t_s: must be points of the motion's time grid within its duration")
    s, v, a = motion.s[idx], motion.v[idx], motion.a[idx]
    p, h, k = path.evaluate(s)
    d, d1, d2 = lateral_offset(ts, changes, base_offset_m)
    T = np.column_stack([np.cos(h), np.sin(h)])
    N = np.column_stack([-np.sin(h), np.cos(h)])
    g = 1.0 - k * d
    pos = p + d[:, None] * N
    vel = (v * g)[:, None] * T + d1[:, None] * N
    acc = (a * g - 2 * v * k * d1)[:, None] * T + (v**2 * k * g + d2)[:, None] * N
    labels = np.full(len(ts), "cruise", dtype=object)
    labels[a > ACCEL_LABEL_MPS2] = "accelerate"
    labels[a < -ACCEL_LABEL_MPS2] = "decelerate"
    labels[v < STOP_SPEED_MPS] = "stop"
    for name, t0, t1 in episodes:
        labels[(ts >= t0) & (ts <= t1)] = name
    for lc in changes:
        labels[(ts >= lc.t_start_s) & (ts <= lc.t_end_s)] = lc.label
    kind = np.array(path.kind, dtype=object)[path.segment_index(s)]
    turning = (kind != "straight") & (kind != "curve") & (s < path.length_m)
    labels[turning] = kind[turning]
    events = [Event(name, t0 + t_offset_s, t1 + t_offset_s) for name, t0, t1 in episodes]
    return Trajectory(vehicle_id, ts + t_offset_s, pos, vel, acc, labels, tuple(events))
