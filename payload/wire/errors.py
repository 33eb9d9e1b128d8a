"""Refusals of the wire schema: :class:`WireError`, its reason codes, and a per-reason counter."""

from __future__ import annotations

from collections import Counter
from enum import StrEnum


class Reason(StrEnum):
    """Why a message (or a value offered to an encoder) was refused; the key of refusal counters."""

    NOT_BYTES = "not_bytes"  # the payload is not bytes-like
    TRUNCATED = "truncated"  # shorter than its header says
    TRAILING_BYTES = "trailing_bytes"  # longer than its header says
    TOO_LARGE = "too_large"  # over the size limit of its message type
    BAD_MAGIC = "bad_magic"  # not a groundwatch message
    BAD_VERSION = "bad_version"  # a version this decoder does not speak
    BAD_TYPE = "bad_type"  # unknown message type, or not the type expected here
    BAD_FLAGS = "bad_flags"  # unknown flag bits, or data in a field its flag says is absent
    BAD_KIND = "bad_kind"  # track batch kind neither local nor fused
    TOO_MANY_RECORDS = "too_many_records"  # record count over the limit
    BAD_SHAPE = "bad_shape"  # array of the wrong shape or dtype (encoder side)
    NOT_FINITE = "not_finite"  # NaN or infinity
    OUT_OF_RANGE = "out_of_range"  # a number outside its sane range
    NONPOSITIVE_VARIANCE = "nonpositive_variance"  # covariance diagonal <= 0
    ASYMMETRIC_COVARIANCE = "asymmetric_covariance"  # encoder given P != P^T
    NOT_PSD = "not_psd"  # covariance not positive semi-definite within tolerance
    DUPLICATE_ID = "duplicate_id"  # one track id twice in one batch
    BAD_CONTRIBUTORS = "bad_contributors"  # contributor mask inconsistent with kind / uav id
    BAD_JSON = "bad_json"  # alert not a JSON object
    BAD_FIELD = "bad_field"  # alert field missing, unknown or of the wrong type
    BAD_TEXT = "bad_text"  # alert text or behaviour name empty, too long or with control characters
    KEY_MISMATCH = "key_mismatch"  # message does not belong on the key it arrived on
    BAD_KEY = "bad_key"  # key outside the key space (payload.keys.KeySpaceError)


class WireError(ValueError):
    """A refused message or value. ``reason`` is a :class:`Reason`; ``field`` names where.

    ``str(err)`` reads ``"<field>: <detail> [<reason>]"``, e.g.
    ``"tracks.covariance[3]: not positive semi-definite (min correlation eigenvalue -0.2) [not_psd]"``.
    """

    def __init__(self, reason: Reason, field: str, detail: str):
        self.reason = Reason(reason)
        self.field = field
        self.detail = detail
        super().__init__(f"{field}: {detail} [{self.reason.value}]")


class Refusals(Counter):
    """Counter of refusals keyed by reason code (str), for a process's status line.

    ``refusals.note(err)`` counts any exception carrying a ``reason`` attribute (WireError,
    payload.keys.KeySpaceError); anything else counts as ``"other"``.
    """

    def note(self, err: BaseException) -> str:
        """Count ``err`` under its reason code and return that code."""
        reason = getattr(err, "reason", "other")
        code = reason.value if isinstance(reason, StrEnum) else str(reason)
        self[code] += 1
        return code

    def summary(self) -> str:
        """``"bad_magic=2 not_finite=1"`` (sorted by reason), or ``"none"``."""
        items = sorted((k, v) for k, v in self.items() if v)
        return " ".join(f"{k}={v}" for k, v in items) if items else "none"
