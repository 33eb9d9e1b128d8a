"""Slowly varying geolocation bias of the emulated sensor (pure maths: arrays and seeded draws, no clock).

White noise on (R, az, el) is what a sensor's data sheet quotes; what a real airborne sensor also has,
and white noise hides, is an error common to every detection of a UAV that changes slowly or not at
all. Two of them are modelled, per UAV:

- **Navigation position error** ``b(t)`` (3,) ENU m: where the UAV really is minus where its autopilot
  says it is (``true = reported + b``). A GNSS-aided navigation solution wanders by metres over tens of
  seconds to minutes; the standard model of such an error is a first-order Gauss-Markov (discrete
  Ornstein-Uhlenbeck) process per axis, stationary, with standard deviation ``sigma`` and time
  constant ``tau``. On the knots ``t_k = k step_s`` (``k >= 0``, anchored at time 0 of the UAV's clock)::

      b_0     ~ N(0, sigma^2)                                   (stationary from the start)
      b_{k+1} = phi b_k + sqrt(1 - phi^2) sigma w_k,  w_k ~ N(0, 1),  phi = exp(-step_s / tau)

  which is the exact discretisation of ``db = -b/tau dt + sigma sqrt(2/tau) dW``: ``Var b_k = sigma^2``
  and ``Corr(b(t), b(t + s)) = exp(-|s| / tau)``. Between knots the value is linearly interpolated
  (``step_s`` << ``tau``: at the defaults, 1 s against 60 s, the interpolation lowers the variance
  between knots by less than 1 %). Defaults (:data:`DEFAULT_BIAS`): ``sigma`` 1.5 m on each of x, y, z
  (the order of a single-frequency GNSS / SBAS position error, 1 sigma) and ``tau`` 60 s.
- **Attitude (boresight) bias** ``(d_az, d_el)`` rad: the residual misalignment between the sensor's
  line of sight and the attitude the vehicle and gimbal report, constant per UAV, drawn once from
  ``N(0, attitude_sigma^2)`` per angle; default 1 mrad (a calibrated gimbal's boresight residual).
  It is added to the measured azimuth and elevation (sensor frame).

Determinism: a UAV's draws come from their own random streams, seeded by ``(seed, uav_id)`` and the
tag :data:`BIAS_STREAM`, so turning the bias on does not change the detection noise's draws (that
stream is ``(seed, uav_id, sensor_id)``, sitl.sensor_process). The walk's innovations are drawn in
fixed blocks of :data:`BLOCK_KNOTS` knots, block ``j`` from the stream ``(seed, uav_id, BIAS_STREAM,
1, 2, j)`` (``b_0`` from ``(..., 1, 1)``, the attitude bias from ``(..., 2)``; no stream ends in a 0,
which numpy's SeedSequence would drop), so the value at a time is a pure function of the seed, the
parameters and the time: it does not depend on how often, or in what order, it was asked for.

The application (the sensor generates its measurements as if it stood at ``reported + b(t)``, and
adds the attitude bias to the measured angles) is sitl.sensor_process's ``UavSensor.scan_at``; the
payload keeps the reported pose, so the targets it places come out shifted by about ``-b`` (plus the
attitude bias's ground effect, ``R`` times the angle).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

__all__ = ["BIAS_STREAM", "BLOCK_KNOTS", "DEFAULT_BIAS", "BiasParams", "GaussMarkovWalk", "UavBias",
           "gauss_markov_phi"]

BIAS_STREAM = 0x62696173  # "bias": the tag that keeps the bias's random streams apart from the noise's
BLOCK_KNOTS = 1024  # knots of the walk drawn per block (the draws are the same whatever the queries)


def gauss_markov_phi(dt_s: float, tau_s: float) -> float:
    """The first-order Gauss-Markov transition ``phi = exp(-dt / tau)`` over ``dt_s`` with time constant
    ``tau_s``."""
    return math.exp(-float(dt_s) / float(tau_s))


def _check(name: str, v: float, *, positive: bool) -> float:
    v = float(v)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name}={v!r}: must be finite and {'> 0' if positive else '>= 0'}")
    return v


@dataclass(frozen=True)
class BiasParams:
    """Magnitudes of the bias: ``nav_sigma_m`` stationary std of the navigation error per ENU axis (m),
    ``nav_tau_s`` its time constant (s), ``attitude_sigma_rad`` std of the constant azimuth and elevation
    bias (rad), ``step_s`` the walk's knot spacing (s)."""

    nav_sigma_m: float = 1.5
    nav_tau_s: float = 60.0
    attitude_sigma_rad: float = 1e-3
    step_s: float = 1.0

    def __post_init__(self) -> None:
        _check("nav_sigma_m", self.nav_sigma_m, positive=False)
        _check("nav_tau_s", self.nav_tau_s, positive=True)
        _check("attitude_sigma_rad", self.attitude_sigma_rad, positive=False)
        _check("step_s", self.step_s, positive=True)

    def as_dict(self) -> dict:
        return {"nav_sigma_m": self.nav_sigma_m, "nav_tau_s": self.nav_tau_s,
                "attitude_sigma_rad": self.attitude_sigma_rad, "step_s": self.step_s}


DEFAULT_BIAS = BiasParams()


def _seed_words(seed: Sequence[int] | int) -> list[int]:
    words = [int(seed)] if np.ndim(seed) == 0 else [int(s) for s in seed]
    if not words or any(w < 0 for w in words):
        raise ValueError(f"seed={seed!r}: must be one or more integers >= 0")
    return words


class GaussMarkovWalk:
    """A stationary first-order Gauss-Markov walk in ``dims`` independent axes, std ``sigma``, time
    constant ``tau_s``, on knots ``k step_s`` (k >= 0) linearly interpolated; seeded by ``seed`` (one or
    more integers >= 0). :meth:`at` is a pure function of the time (blocks are drawn on demand and
    cached; asking again, or in another order, gives the same bits)."""

    def __init__(self, sigma: float, tau_s: float, seed: Sequence[int] | int, *, dims: int = 3,
                 step_s: float = 1.0):
        self.sigma = _check("sigma", sigma, positive=False)
        self.tau_s = _check("tau_s", tau_s, positive=True)
        self.step_s = _check("step_s", step_s, positive=True)
        if isinstance(dims, bool) or not isinstance(dims, int) or dims < 1:
            raise ValueError(f"dims={dims!r}: must be an integer >= 1")
        self.dims = dims
        self.seed = _seed_words(seed)
        self.phi = gauss_markov_phi(self.step_s, self.tau_s)
        # sigma sqrt(1 - phi^2), without the cancellation of 1 - phi^2 for step << tau
        self._gain = self.sigma * math.sqrt(-math.expm1(-2.0 * self.step_s / self.tau_s))
        b0 = np.random.default_rng([*self.seed, 1]).standard_normal(dims) * self.sigma
        self._starts: list[np.ndarray] = [b0]  # the state at knot j * BLOCK_KNOTS, block j = index
        self._cache: dict[int, np.ndarray] = {}

    def _knots_of_block(self, j: int) -> np.ndarray:
        """Knots ``j B .. (j + 1) B`` (B + 1, dims) of block ``j``."""
        got = self._cache.get(j)
        if got is not None:
            return got
        while len(self._starts) <= j:  # the start of block i + 1 is the end of block i
            self._starts.append(self._knots_of_block(len(self._starts) - 1)[-1].copy())
        start = self._starts[j]
        w = np.random.default_rng([*self.seed, 2, j]).standard_normal((BLOCK_KNOTS, self.dims))
        # y[n] = phi y[n-1] + gain w[n], y[-1] = start
        y = lfilter([self._gain], [1.0, -self.phi], w, axis=0, zi=(self.phi * start)[None, :])[0]
        knots = np.vstack([start[None, :], y])
        if len(self._cache) >= 4:
            self._cache.pop(next(iter(self._cache)))
        self._cache[j] = knots
        return knots

    def knot(self, k: int) -> np.ndarray:
        """The value (dims,) at knot ``k`` (time ``k step_s``)."""
        if k < 0:
            raise ValueError(f"k={k!r}: knots start at 0")
        j, i = divmod(int(k), BLOCK_KNOTS)
        return self._knots_of_block(j)[i].copy()

    def knots(self, k_start: int, k_stop: int) -> np.ndarray:
        """Values (k_stop - k_start, dims) at knots ``k_start .. k_stop - 1`` (as :meth:`knot` gives them)."""
        if not 0 <= k_start <= k_stop:
            raise ValueError(f"knots({k_start!r}, {k_stop!r}): need 0 <= start <= stop")
        parts = []
        k = k_start
        while k < k_stop:
            j, i = divmod(k, BLOCK_KNOTS)
            n = min(BLOCK_KNOTS - i, k_stop - k)
            parts.append(self._knots_of_block(j)[i:i + n])
            k += n
        return np.vstack(parts) if parts else np.zeros((0, self.dims))

    def at(self, t_s: float) -> np.ndarray:
        """The value (dims,) at time ``t_s`` >= 0 (linear between the knots around it)."""
        t = float(t_s)
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"t_s={t_s!r}: must be a finite time >= 0 (the walk starts at 0)")
        u = t / self.step_s
        k = math.floor(u)
        f = u - k
        a = self.knot(k)
        if f == 0.0:
            return a
        return a + f * (self.knot(k + 1) - a)

    def at_many(self, t_s: np.ndarray) -> np.ndarray:
        """Values (n, dims) at the times (n,)."""
        return np.array([self.at(t) for t in np.asarray(t_s, dtype=float).reshape(-1)]).reshape(-1, self.dims)


class UavBias:
    """One UAV's bias realisation: :meth:`nav_bias_enu` (the navigation error walk, true - reported
    position) and :attr:`attitude_bias_rad` (constant ``(d_az, d_el)``), seeded by ``(seed, uav_id)``."""

    def __init__(self, params: BiasParams, seed: int, uav_id: int):
        if not isinstance(params, BiasParams):
            raise ValueError(f"params={params!r}: must be a sitl.sensor_bias.BiasParams")
        self.params = params
        self.seed_key = [*_seed_words(seed), int(uav_id), BIAS_STREAM]
        self.nav = GaussMarkovWalk(params.nav_sigma_m, params.nav_tau_s, [*self.seed_key, 1], dims=3,
                                   step_s=params.step_s)
        d = np.random.default_rng([*self.seed_key, 2]).standard_normal(2) * params.attitude_sigma_rad
        self.attitude_bias_rad: tuple[float, float] = (float(d[0]), float(d[1]))

    def nav_bias_enu(self, t_s: float) -> np.ndarray:
        """``b(t)`` (3,) ENU m at UAV time ``t_s``: the sensor really stands at ``reported + b(t)``."""
        return self.nav.at(t_s)

    def as_dict(self) -> dict:
        """What a record keeps of this realisation (parameters, the seed words, the attitude bias)."""
        return {**self.params.as_dict(), "seed_key": list(self.seed_key),
                "attitude_bias_rad": list(self.attitude_bias_rad)}
