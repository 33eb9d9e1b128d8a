"""DetectionBatch: one sensor scan of range/azimuth/elevation detections, and its binary encoding.

Angles are in the SENSOR frame (DESIGN.md: FRD-like, azimuth = atan2(y_s, x_s) clockwise from
boresight, elevation = atan2(-z_s, hypot(x_s, y_s)) positive up), one time ``t_s`` for the scan.

Wire layout: the 28-byte header of :mod:`payload.wire.header` (msg_type 1, ``aux`` = sensor_id,
flags bit 0 = detection ids present, bit 1 = SNR present) then ``count`` packed 56-byte records::

    range_m f64 | azimuth_rad f64 | elevation_rad f64 | sigma_range_m f64 | sigma_azimuth_rad f64 |
    sigma_elevation_rad f64 | detection_id u32 | snr_db f32

An absent optional field is zero on the wire (anything else is refused, ``bad_flags``).
float64 throughout: the round trip is exact, so a noise-free detection inverts exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from payload.keys import MAX_UAV_ID, MIN_UAV_ID
from payload.wire import checks
from payload.wire.errors import Reason, WireError
from payload.wire.header import (
    HEADER_SIZE,
    MAX_SEQ,
    MAX_T_S,
    MSG_DETECTIONS,
    as_buffer,
    pack_header,
    parse_header,
)

FLAG_DETECTION_ID = 0x01
FLAG_SNR = 0x02
_KNOWN_FLAGS = FLAG_DETECTION_ID | FLAG_SNR

MAX_DETECTIONS = 100_000
MAX_RANGE_M = 1.0e6
MAX_SIGMA_RANGE_M = 1.0e5
MIN_SNR_DB, MAX_SNR_DB = -100.0, 200.0
MAX_SENSOR_ID = 2**16 - 1
MAX_DETECTION_ID = 2**32 - 1

DETECTION_DTYPE = np.dtype(
    [
        ("range_m", "<f8"),
        ("azimuth_rad", "<f8"),
        ("elevation_rad", "<f8"),
        ("sigma_range_m", "<f8"),
        ("sigma_azimuth_rad", "<f8"),
        ("sigma_elevation_rad", "<f8"),
        ("detection_id", "<u4"),
        ("snr_db", "<f4"),
    ]
)
DETECTION_RECORD_SIZE = DETECTION_DTYPE.itemsize  # 56
DETECTION_HEADER_SIZE = HEADER_SIZE  # 28

_FLOAT_FIELDS = (
    "range_m",
    "azimuth_rad",
    "elevation_rad",
    "sigma_range_m",
    "sigma_azimuth_rad",
    "sigma_elevation_rad",
)


@dataclass(frozen=True, eq=False)
class DetectionBatch:
    """One scan of one sensor on one UAV; every array has shape (n,), read-only float64.

    Construction validates everything (the decoder builds through it, so the encoder can never
    send what the decoder would refuse): ``uav_id`` 1..64, ``sensor_id`` u16, ``seq`` u32,
    ``t_s`` finite in [0, 1e11]; ``range_m`` in (0, 1e6]; ``|azimuth_rad| <= pi``;
    ``|elevation_rad| <= pi/2``; sigmas > 0 (range <= 1e5 m, angles <= pi); optional
    ``detection_id`` (n,) uint32 and ``snr_db`` (n,) float32 in [-100, 200] dB.
    Raises :class:`~payload.wire.errors.WireError` (a ValueError) naming the field and index.
    """

    uav_id: int
    t_s: float
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    sigma_range_m: np.ndarray
    sigma_azimuth_rad: np.ndarray
    sigma_elevation_rad: np.ndarray
    sensor_id: int = 0
    seq: int = 0
    detection_id: np.ndarray | None = None
    snr_db: np.ndarray | None = None
    _n: int = field(init=False, repr=False, default=0)

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav_id", checks.check_int("detections.uav_id", self.uav_id, MIN_UAV_ID, MAX_UAV_ID))
        s(self, "sensor_id", checks.check_int("detections.sensor_id", self.sensor_id, 0, MAX_SENSOR_ID))
        s(self, "seq", checks.check_int("detections.seq", self.seq, 0, MAX_SEQ))
        s(self, "t_s", checks.check_scalar("detections.t_s", self.t_s, 0.0, MAX_T_S))
        r = np.asarray(self.range_m)
        if r.ndim != 1:
            raise WireError(Reason.BAD_SHAPE, "detections.range_m", f"shape {r.shape}, expected (n,)")
        n = r.shape[0]
        if n > MAX_DETECTIONS:
            raise WireError(Reason.TOO_MANY_RECORDS, "detections", f"{n} > {MAX_DETECTIONS}")
        s(self, "_n", n)
        for name in _FLOAT_FIELDS:
            s(self, name, checks.as_float_array(f"detections.{name}", getattr(self, name), (n,)))
        checks.check_range("detections.range_m", self.range_m, 0.0, MAX_RANGE_M, lo_open=True)
        checks.check_range("detections.azimuth_rad", self.azimuth_rad, -np.pi, np.pi)
        checks.check_range("detections.elevation_rad", self.elevation_rad, -np.pi / 2, np.pi / 2)
        checks.check_range(
            "detections.sigma_range_m", self.sigma_range_m, 0.0, MAX_SIGMA_RANGE_M, lo_open=True
        )
        checks.check_range("detections.sigma_azimuth_rad", self.sigma_azimuth_rad, 0.0, np.pi, lo_open=True)
        checks.check_range(
            "detections.sigma_elevation_rad", self.sigma_elevation_rad, 0.0, np.pi, lo_open=True
        )
        if self.detection_id is not None:
            ids = checks.as_uint_array(
                "detections.detection_id", self.detection_id, (n,), np.uint32, MAX_DETECTION_ID
            )
            s(self, "detection_id", ids)
        if self.snr_db is not None:
            snr = checks.as_float_array("detections.snr_db", self.snr_db, (n,))
            checks.check_range("detections.snr_db", snr, MIN_SNR_DB, MAX_SNR_DB)
            snr32 = snr.astype(np.float32)  # the wire holds f32: keep exactly what the peer will see
            snr32.flags.writeable = False
            s(self, "snr_db", snr32)

    def __len__(self) -> int:
        return self._n

    @property
    def flags(self) -> int:
        """The header flag bits of this batch."""
        return (FLAG_DETECTION_ID if self.detection_id is not None else 0) | (
            FLAG_SNR if self.snr_db is not None else 0
        )


def encode_detection_batch(batch: DetectionBatch) -> bytes:
    """Bytes of ``batch``: 28 + 56 n (module doc)."""
    if not isinstance(batch, DetectionBatch):
        raise WireError(Reason.BAD_TYPE, "batch", f"{type(batch).__name__} is not a DetectionBatch")
    recs = np.zeros(len(batch), dtype=DETECTION_DTYPE)
    for name in _FLOAT_FIELDS:
        recs[name] = getattr(batch, name)
    if batch.detection_id is not None:
        recs["detection_id"] = batch.detection_id
    if batch.snr_db is not None:
        recs["snr_db"] = batch.snr_db
    head = pack_header(
        MSG_DETECTIONS, batch.flags, len(batch), batch.uav_id, batch.sensor_id, batch.seq, batch.t_s
    )
    return head + recs.tobytes()


def decode_detection_batch(data: bytes | bytearray | memoryview) -> DetectionBatch:
    """Parse and validate a detection batch; raise WireError with the reason otherwise."""
    buf = as_buffer(data)
    header = parse_header(buf, MSG_DETECTIONS, DETECTION_RECORD_SIZE, MAX_DETECTIONS, "detection")
    flags = int(header["flags"])
    if flags & ~_KNOWN_FLAGS:
        raise WireError(Reason.BAD_FLAGS, "header.flags", f"unknown bits {flags & ~_KNOWN_FLAGS:#04x}")
    count = int(header["count"])
    recs = np.frombuffer(buf, dtype=DETECTION_DTYPE, count=count, offset=HEADER_SIZE)
    ids = recs["detection_id"]
    snr = recs["snr_db"]
    if not flags & FLAG_DETECTION_ID and ids.any():
        raise WireError(Reason.BAD_FLAGS, "detections.detection_id", "present but the flag says absent")
    if not flags & FLAG_SNR and (snr.view("<u4") != 0).any():
        raise WireError(Reason.BAD_FLAGS, "detections.snr_db", "present but the flag says absent")
    return DetectionBatch(
        uav_id=int(header["uav_id"]),
        sensor_id=int(header["aux"]),
        seq=int(header["seq"]),
        t_s=float(header["t_s"]),
        detection_id=checks.readonly(ids.astype(np.uint32)) if flags & FLAG_DETECTION_ID else None,
        snr_db=checks.readonly(snr.astype(np.float32)) if flags & FLAG_SNR else None,
        **{name: recs[name] for name in _FLOAT_FIELDS},
    )
