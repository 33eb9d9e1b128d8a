"""TrackBatch: local or fused tracks of one UAV at one time, and their binary encoding.

State order ``[x, vx, ax, y, vy, ay]`` (ENU metres, m/s, m/s^2; DESIGN.md), covariance (6, 6) in
the same order. Track ids are uint64; what they mean (local ids, globally agreed fused ids) is the
tracker's business, the wire only refuses a duplicate id within one batch.

Wire layout: the 28-byte header of :mod:`payload.wire.header` (msg_type 2, ``aux`` = kind: 0 local,
1 fused; flags must be 0) then ``count`` packed 256-byte records::

    track_id u64 | t_update_s f64 | state 6 x f64 | cov_upper 21 x f64 | age_s f64 |
    contributors u64 | n_updates u32 | n_misses u16 | status u8 | reserved u8 (0)

``cov_upper`` is the upper triangle row by row, diagonal included (``numpy.triu_indices(6)``):
P00 P01 .. P05 P11 .. P15 .. P55; the decoder mirrors it, so a decoded covariance is exactly
symmetric. ``status`` bit 0 = confirmed, bit 1 = coasting (no detection at the last scan).
``contributors`` bit ``uav_id - 1`` is set for each UAV whose local track went into the estimate.

Why float64 for the covariance (168 of the 256 bytes): it feeds Covariance Intersection, which
inverts it; float32 rounding (relative 6e-8) amplified by the condition number of a fresh
track's covariance can make a valid, nearly singular covariance indefinite and have it refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from payload.keys import MAX_UAV_ID, MIN_UAV_ID
from payload.wire import checks
from payload.wire.errors import Reason, WireError
from payload.wire.header import (
    HEADER_SIZE,
    MAX_SEQ,
    MAX_T_S,
    MSG_TRACKS,
    as_buffer,
    pack_header,
    parse_header,
)

KIND_LOCAL = 0
KIND_FUSED = 1
_KIND_CODES = {"local": KIND_LOCAL, "fused": KIND_FUSED}
_KIND_NAMES = {v: k for k, v in _KIND_CODES.items()}

STATUS_CONFIRMED = 0x01
STATUS_COASTING = 0x02
_KNOWN_STATUS = STATUS_CONFIRMED | STATUS_COASTING

MAX_TRACKS = 20_000
STATE_NAMES = ("x", "vx", "ax", "y", "vy", "ay")
# Sanity bounds of the state, per component: garbage beyond them, not physics.
STATE_LIMITS = np.array([1.0e7, 1.0e4, 1.0e5, 1.0e7, 1.0e4, 1.0e5])
MAX_VARIANCE = 1.0e14
SYMMETRY_TOLERANCE = 1e-9  # |P_ij - P_ji| <= tol * sqrt(P_ii P_jj), encoder side
PSD_TOLERANCE = 1e-8  # min eigenvalue of the correlation matrix D^-1/2 P D^-1/2 >= -tol
TIME_SLACK_S = 1e-6  # t_update_s may exceed the batch time t_s by at most this
MAX_N_UPDATES = 2**32 - 1
MAX_N_MISSES = 2**16 - 1

TRIU_ROWS, TRIU_COLS = np.triu_indices(6)
_STRICT_ROWS, _STRICT_COLS = np.triu_indices(6, 1)

TRACK_DTYPE = np.dtype(
    [
        ("track_id", "<u8"),
        ("t_update_s", "<f8"),
        ("state", "<f8", (6,)),
        ("cov_upper", "<f8", (21,)),
        ("age_s", "<f8"),
        ("contributors", "<u8"),
        ("n_updates", "<u4"),
        ("n_misses", "<u2"),
        ("status", "u1"),
        ("reserved", "u1"),
    ]
)
TRACK_RECORD_SIZE = TRACK_DTYPE.itemsize  # 256
TRACK_HEADER_SIZE = HEADER_SIZE  # 28

TrackKind = Literal["local", "fused"]


def uav_bit(uav_id: int) -> int:
    """The contributor-mask bit of ``uav_id`` (1..64): ``1 << (uav_id - 1)``."""
    return 1 << (checks.check_int("uav_id", uav_id, MIN_UAV_ID, MAX_UAV_ID) - 1)


def covariance_from_upper(upper: np.ndarray) -> np.ndarray:
    """(n, 21) upper triangles (``triu_indices(6)`` order) -> (n, 6, 6) symmetric matrices."""
    n = upper.shape[0]
    P = np.empty((n, 6, 6))
    P[:, TRIU_ROWS, TRIU_COLS] = upper
    P[:, TRIU_COLS, TRIU_ROWS] = upper
    return P


def check_variances(field_name: str, P: np.ndarray) -> np.ndarray:
    """Refuse (n, 6, 6) covariances with non-finite entries or a diagonal outside (0, 1e14];
    return the (n, 6) diagonal."""
    checks.check_finite(field_name, P)
    d = np.diagonal(P, axis1=1, axis2=2)
    bad = (d <= 0.0) | (d > MAX_VARIANCE)
    if bad.any():
        i, j = checks.first_index(bad)
        raise WireError(
            Reason.NONPOSITIVE_VARIANCE if d[i, j] <= 0 else Reason.OUT_OF_RANGE,
            f"{field_name}[{i}] ({STATE_NAMES[j]})",
            f"variance {d[i, j]!r} outside (0, {MAX_VARIANCE}]",
        )
    return d


def check_covariance(field_name: str, P: np.ndarray) -> None:
    """Refuse symmetric (n, 6, 6) covariances that :func:`check_variances` refuses, or whose
    correlation matrix ``C = D^-1/2 P D^-1/2`` has an entry beyond 1 + tol or a smallest
    eigenvalue below ``-PSD_TOLERANCE`` (not positive semi-definite).

    The correlation form makes the PSD test scale-free (metres against m/s^2) and bounded (the
    |C_ij| <= 1 test first, so the factorisation never sees huge numbers). Vectorised: one batched
    Cholesky of ``C + tol I`` over all tracks; only when it fails, ``eigvalsh`` names the track.
    """
    d = check_variances(field_name, P)
    if P.shape[0] == 0:
        return
    s = 1.0 / np.sqrt(d)
    corr = P * s[:, :, None] * s[:, None, :]
    over = (np.abs(corr) > 1.0 + PSD_TOLERANCE).any(axis=(1, 2))
    if over.any():
        i = int(np.argmax(over))
        raise WireError(Reason.NOT_PSD, f"{field_name}[{i}]", "a correlation coefficient exceeds 1")
    try:  # fast path: C + tol I positive definite <=> min eigenvalue of C > -tol, for every track
        np.linalg.cholesky(corr + PSD_TOLERANCE * np.eye(6))
        return
    except np.linalg.LinAlgError:
        pass  # some track fails: find which, and by how much
    low = np.linalg.eigvalsh(corr)[:, 0]
    bad_psd = ~(low >= -PSD_TOLERANCE)
    if bad_psd.any():
        i = int(np.argmax(bad_psd))
        raise WireError(
            Reason.NOT_PSD,
            f"{field_name}[{i}]",
            f"not positive semi-definite (min correlation eigenvalue {low[i]:.3g} < -{PSD_TOLERANCE})",
        )


def _as_array(field_name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise WireError(Reason.BAD_SHAPE, field_name, f"not an array ({exc})") from None


@dataclass(frozen=True, eq=False)
class TrackBatch:
    """Tracks of one UAV (``uav_id`` 1..64) of ``kind`` local or fused, valid at time ``t_s``.

    Arrays (read-only after construction): ``track_id`` (n,) uint64, ``state`` (n, 6) float64,
    ``covariance`` (n, 6, 6) float64, ``t_update_s`` (n,) time of the last detection or fusion
    (default ``t_s``; must be in [0, t_s + 1e-6]), ``age_s`` (n,) >= 0 (default 0; a local track's
    time since its first detection, a fused track's time since its global id began naming it: the
    tenure of payload.tracking.track_fusion, ``t_s - age_s`` alike on every UAV),
    ``n_updates`` (n,) uint32 (default 0), ``n_misses`` (n,) uint16 consecutive scans without a
    detection (default 0), ``confirmed`` (n,) bool (default True), ``coasting`` (n,) bool
    (default False), ``contributors`` (n,) uint64 mask (default: the UAV's own bit; local tracks
    must carry exactly that, fused tracks any non-zero mask).

    Construction validates everything (module doc for the covariance rules), raising
    :class:`~payload.wire.errors.WireError` naming field and index; the stored covariance is the
    mirrored upper triangle, exactly symmetric, i.e. exactly what a decoder will see.
    """

    uav_id: int
    kind: TrackKind
    t_s: float
    track_id: np.ndarray
    state: np.ndarray
    covariance: np.ndarray
    t_update_s: np.ndarray | None = None
    age_s: np.ndarray | None = None
    n_updates: np.ndarray | None = None
    n_misses: np.ndarray | None = None
    confirmed: np.ndarray | None = None
    coasting: np.ndarray | None = None
    contributors: np.ndarray | None = None
    seq: int = 0
    _n: int = field(init=False, repr=False, default=0)

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav_id", checks.check_int("tracks.uav_id", self.uav_id, MIN_UAV_ID, MAX_UAV_ID))
        if self.kind not in _KIND_CODES:
            raise WireError(Reason.BAD_KIND, "tracks.kind", f"{self.kind!r} is neither 'local' nor 'fused'")
        s(self, "seq", checks.check_int("tracks.seq", self.seq, 0, MAX_SEQ))
        s(self, "t_s", checks.check_scalar("tracks.t_s", self.t_s, 0.0, MAX_T_S))
        ids = _as_array("tracks.track_id", self.track_id)
        if ids.ndim != 1:
            raise WireError(Reason.BAD_SHAPE, "tracks.track_id", f"shape {ids.shape}, expected (n,)")
        n = ids.shape[0]
        if n > MAX_TRACKS:
            raise WireError(Reason.TOO_MANY_RECORDS, "tracks", f"{n} > {MAX_TRACKS}")
        s(self, "_n", n)
        ids = checks.as_uint_array("tracks.track_id", self.track_id, (n,), np.uint64, 2**64 - 1)
        if n > 1:
            srt = np.sort(ids)
            dup = srt[1:] == srt[:-1]
            if dup.any():
                raise WireError(
                    Reason.DUPLICATE_ID, "tracks.track_id", f"{int(srt[int(np.argmax(dup))])} twice"
                )
        s(self, "track_id", ids)

        state = checks.as_float_array("tracks.state", self.state, (n, 6))
        checks.check_finite("tracks.state", state, STATE_NAMES)
        over = np.abs(state) > STATE_LIMITS
        if over.any():
            i, j = checks.first_index(over)
            raise WireError(
                Reason.OUT_OF_RANGE,
                f"tracks.state[{i}, {j}] ({STATE_NAMES[j]})",
                f"{state[i, j]!r} beyond +-{STATE_LIMITS[j]:g}",
            )
        s(self, "state", state)

        P = checks.as_float_array("tracks.covariance", self.covariance, (n, 6, 6))
        d = check_variances("tracks.covariance", P)
        if n:
            upper, lower = P[:, _STRICT_ROWS, _STRICT_COLS], P[:, _STRICT_COLS, _STRICT_ROWS]
            scale = np.sqrt(d[:, _STRICT_ROWS] * d[:, _STRICT_COLS])
            asym = np.abs(upper - lower) > SYMMETRY_TOLERANCE * scale
            if asym.any():
                i, k = checks.first_index(asym)
                r, c = int(_STRICT_ROWS[k]), int(_STRICT_COLS[k])
                raise WireError(
                    Reason.ASYMMETRIC_COVARIANCE,
                    f"tracks.covariance[{i}]",
                    f"P[{r},{c}]={P[i, r, c]!r} != P[{c},{r}]={P[i, c, r]!r}",
                )
        P = covariance_from_upper(P[:, TRIU_ROWS, TRIU_COLS])
        check_covariance("tracks.covariance", P)
        P.flags.writeable = False
        s(self, "covariance", P)

        t_upd = np.full(n, self.t_s) if self.t_update_s is None else self.t_update_s
        t_upd = checks.as_float_array("tracks.t_update_s", t_upd, (n,))
        checks.check_range("tracks.t_update_s", t_upd, 0.0, self.t_s + TIME_SLACK_S)
        s(self, "t_update_s", t_upd)
        age = checks.as_float_array("tracks.age_s", np.zeros(n) if self.age_s is None else self.age_s, (n,))
        checks.check_range("tracks.age_s", age, 0.0, MAX_T_S)
        s(self, "age_s", age)

        zeros = np.zeros(n, dtype=np.uint32)
        s(
            self,
            "n_updates",
            checks.as_uint_array(
                "tracks.n_updates",
                zeros if self.n_updates is None else self.n_updates,
                (n,),
                np.uint32,
                MAX_N_UPDATES,
            ),
        )
        s(
            self,
            "n_misses",
            checks.as_uint_array(
                "tracks.n_misses",
                zeros if self.n_misses is None else self.n_misses,
                (n,),
                np.uint16,
                MAX_N_MISSES,
            ),
        )
        s(
            self,
            "confirmed",
            checks.as_bool_array(
                "tracks.confirmed", np.ones(n, bool) if self.confirmed is None else self.confirmed, (n,)
            ),
        )
        s(
            self,
            "coasting",
            checks.as_bool_array(
                "tracks.coasting", np.zeros(n, bool) if self.coasting is None else self.coasting, (n,)
            ),
        )

        own = np.uint64(1 << (self.uav_id - 1))
        mask = np.full(n, own, dtype=np.uint64) if self.contributors is None else self.contributors
        mask = checks.as_uint_array("tracks.contributors", mask, (n,), np.uint64, 2**64 - 1)
        bad = mask != own if self.kind == "local" else mask == 0
        if bad.any():
            i = int(np.argmax(bad))
            rule = f"must be {int(own):#x} (own bit) for local tracks" if self.kind == "local" else "is zero"
            raise WireError(Reason.BAD_CONTRIBUTORS, f"tracks.contributors[{i}]", f"{int(mask[i]):#x} {rule}")
        s(self, "contributors", mask)

    def __len__(self) -> int:
        return self._n


def encode_track_batch(batch: TrackBatch) -> bytes:
    """Bytes of ``batch``: 28 + 256 n (module doc). Vectorised over tracks."""
    if not isinstance(batch, TrackBatch):
        raise WireError(Reason.BAD_TYPE, "batch", f"{type(batch).__name__} is not a TrackBatch")
    recs = np.zeros(len(batch), dtype=TRACK_DTYPE)
    recs["track_id"] = batch.track_id
    recs["t_update_s"] = batch.t_update_s
    recs["state"] = batch.state
    recs["cov_upper"] = batch.covariance[:, TRIU_ROWS, TRIU_COLS]
    recs["age_s"] = batch.age_s
    recs["contributors"] = batch.contributors
    recs["n_updates"] = batch.n_updates
    recs["n_misses"] = batch.n_misses
    recs["status"] = (batch.confirmed * STATUS_CONFIRMED) | (batch.coasting * STATUS_COASTING)
    head = pack_header(MSG_TRACKS, 0, len(batch), batch.uav_id, _KIND_CODES[batch.kind], batch.seq, batch.t_s)
    return head + recs.tobytes()


def decode_track_batch(data: bytes | bytearray | memoryview) -> TrackBatch:
    """Parse and validate a track batch; raise WireError with the reason otherwise."""
    buf = as_buffer(data)
    header = parse_header(buf, MSG_TRACKS, TRACK_RECORD_SIZE, MAX_TRACKS, "track")
    if int(header["flags"]) != 0:
        raise WireError(Reason.BAD_FLAGS, "header.flags", f"{int(header['flags']):#04x}, tracks define none")
    kind = _KIND_NAMES.get(int(header["aux"]))
    if kind is None:
        raise WireError(
            Reason.BAD_KIND, "header.kind", f"{int(header['aux'])} is neither 0 (local) nor 1 (fused)"
        )
    count = int(header["count"])
    recs = np.frombuffer(buf, dtype=TRACK_DTYPE, count=count, offset=HEADER_SIZE)
    status = recs["status"]
    unknown = status & np.uint8(0xFF ^ _KNOWN_STATUS)
    if unknown.any():
        i = int(np.argmax(unknown != 0))
        raise WireError(Reason.BAD_FLAGS, f"tracks.status[{i}]", f"unknown bits in {int(status[i]):#04x}")
    if recs["reserved"].any():
        i = int(np.argmax(recs["reserved"] != 0))
        raise WireError(Reason.BAD_FLAGS, f"tracks.reserved[{i}]", "must be 0")
    upper = recs["cov_upper"]
    checks.check_finite("tracks.covariance_upper", upper)
    return TrackBatch(
        uav_id=int(header["uav_id"]),
        kind=kind,
        t_s=float(header["t_s"]),
        seq=int(header["seq"]),
        track_id=recs["track_id"],
        state=recs["state"],
        covariance=covariance_from_upper(upper),
        t_update_s=recs["t_update_s"],
        age_s=recs["age_s"],
        n_updates=recs["n_updates"],
        n_misses=recs["n_misses"],
        confirmed=(status & STATUS_CONFIRMED) != 0,
        coasting=(status & STATUS_COASTING) != 0,
        contributors=recs["contributors"],
    )
