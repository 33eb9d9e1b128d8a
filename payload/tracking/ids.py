"""Track ids: unique, monotonically increasing uint64, never reused, never colliding across UAVs or restarts.

Layout of a local track id (most significant bits first)::

    | uav_id : 8 bits | boot : 24 bits | seq : 32 bits |
    id = (uav_id << 56) | (boot << 32) | seq

- ``uav_id`` is the UAV's number (the swarm uses 1..64, see payload.keys; a MAVLink system id is 8
  bits), so ids of different UAVs never collide, and sorting ids sorts by UAV first (track fusion
  relies on neither, but it helps a reader: ``split_track_id`` recovers the UAV of any id).
- ``boot`` is a per-UAV process-start number that never repeats within 2**24 starts or 2**24 tenths
  of a second (19.4 days): payload.adapters.boot_counter keeps it in the state directory as a hybrid
  of a counter and the wall clock, so a restarted process never hands out an id an earlier run
  published, even though its ``seq`` starts again at 1.
- ``seq`` counts the tracks of one run from ``start_seq`` (default 1, so no id is ever 0). The
  allocator raises :class:`IdSpaceExhaustedError` rather than wrap after 2**32 - 1 tracks (at 100 new tracks a
  second, 1.36 years of one run).

Pure: no I/O, no clock; persisting ``boot`` is the process's job.
"""

from __future__ import annotations

import numpy as np

UAV_SHIFT = 56
BOOT_SHIFT = 32
MAX_UAV_FIELD = 2**8 - 1
MAX_BOOT = 2**24 - 1
MAX_SEQ = 2**32 - 1

__all__ = [
    "IdSpaceExhaustedError",
    "TrackIdAllocator",
    "format_track_id",
    "make_track_id",
    "split_track_id",
]


class IdSpaceExhaustedError(RuntimeError):
    """The 32-bit ``seq`` of one run is used up: restart with a new boot counter."""


def _check_field(name: str, value: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name}={value!r}: must be an integer in 0..{hi}")
    value = int(value)
    if not 0 <= value <= hi:
        raise ValueError(f"{name}={value!r}: must be in 0..{hi}")
    return value


def make_track_id(uav_id: int, boot: int, seq: int | np.ndarray) -> np.ndarray:
    """``(uav_id << 56) | (boot << 32) | seq`` as uint64; ``seq`` scalar or (k,) array (module doc)."""
    uav_id = _check_field("uav_id", uav_id, MAX_UAV_FIELD)
    boot = _check_field("boot", boot, MAX_BOOT)
    seq_arr = np.asarray(seq)
    if seq_arr.size and (seq_arr.dtype.kind not in "iu" or seq_arr.min() < 0 or seq_arr.max() > MAX_SEQ):
        raise ValueError(f"seq={seq!r}: must be integers in 0..{MAX_SEQ}")
    prefix = np.uint64((uav_id << UAV_SHIFT) | (boot << BOOT_SHIFT))
    return prefix | seq_arr.astype(np.uint64)


def split_track_id(track_id: int | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`make_track_id`: ``(uav_id, boot, seq)`` arrays (uint64) of the same shape."""
    ids = np.asarray(track_id, dtype=np.uint64)
    uav = ids >> np.uint64(UAV_SHIFT)
    boot = (ids >> np.uint64(BOOT_SHIFT)) & np.uint64(MAX_BOOT)
    seq = ids & np.uint64(MAX_SEQ)
    return uav, boot, seq


def format_track_id(track_id: int) -> str:
    """``"uav.boot.seq"``: how logs, alerts and the console show an id (module doc)."""
    track_id = int(track_id)
    return f"{track_id >> UAV_SHIFT}.{(track_id >> BOOT_SHIFT) & MAX_BOOT}.{track_id & MAX_SEQ}"


class TrackIdAllocator:
    """Hands out the ids of one run: ``make_track_id(uav_id, boot, seq)``, seq = start_seq, start_seq + 1, ..

    Args:
        uav_id: 0..255 (the swarm's UAVs are 1..64).
        boot: 0..2**24 - 1, the persisted process-start number (module doc).
        start_seq: first ``seq`` handed out (default 1).
    """

    def __init__(self, uav_id: int = 1, boot: int = 0, start_seq: int = 1):
        self.uav_id = _check_field("uav_id", uav_id, MAX_UAV_FIELD)
        self.boot = _check_field("boot", boot, MAX_BOOT)
        self._next = _check_field("start_seq", start_seq, MAX_SEQ)

    @property
    def next_seq(self) -> int:
        """The ``seq`` the next allocated id will carry."""
        return self._next

    def allocate(self, k: int) -> np.ndarray:
        """``k`` new ids, (k,) uint64, strictly increasing and greater than every id handed out before."""
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
            raise ValueError(f"k={k!r}: must be an integer >= 0")
        k = int(k)
        if self._next + k - 1 > MAX_SEQ:
            raise IdSpaceExhaustedError(
                f"seq would pass {MAX_SEQ} (next {self._next}, asked {k}): restart with a new boot counter"
            )
        seq = np.arange(self._next, self._next + k, dtype=np.uint64)
        self._next += k
        return make_track_id(self.uav_id, self.boot, seq)
