"""Vectorised value checks shared by the binary messages: each raises WireError at the first bad element."""

from __future__ import annotations

import numpy as np

from payload.wire.errors import Reason, WireError


def first_index(mask: np.ndarray) -> tuple[int, ...]:
    """Index tuple of the first True element of ``mask`` (which must hold one)."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(mask)), mask.shape))


def where(field: str, index: tuple[int, ...], names: tuple[str, ...] | None = None) -> str:
    """``field[i]`` or ``field[i, j] (name_j)`` for error messages."""
    text = f"{field}[{', '.join(str(i) for i in index)}]"
    if names is not None and len(index) == 2:
        text += f" ({names[index[1]]})"
    return text


def check_finite(field: str, a: np.ndarray, names: tuple[str, ...] | None = None) -> None:
    """Refuse NaN and infinities in ``a`` (any shape)."""
    bad = ~np.isfinite(a)
    if bad.any():
        i = first_index(bad)
        raise WireError(Reason.NOT_FINITE, where(field, i, names), f"{a[i]!r} is not finite")


def check_range(
    field: str,
    a: np.ndarray,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    names: tuple[str, ...] | None = None,
) -> None:
    """Refuse non-finite values and values outside ``[lo, hi]`` (``(lo, hi]`` when ``lo_open``)."""
    check_finite(field, a, names)
    low = a <= lo if lo_open else a < lo
    bad = low | (a > hi)
    if bad.any():
        i = first_index(bad)
        bracket = "(" if lo_open else "["
        raise WireError(Reason.OUT_OF_RANGE, where(field, i, names), f"{a[i]!r} outside {bracket}{lo}, {hi}]")


def check_int(field: str, value: object, lo: int, hi: int) -> int:
    """A Python/numpy integer (not bool) in ``[lo, hi]``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise WireError(Reason.BAD_SHAPE, field, f"{value!r} is not an integer")
    if not lo <= int(value) <= hi:
        raise WireError(Reason.OUT_OF_RANGE, field, f"{value!r} outside [{lo}, {hi}]")
    return int(value)


def check_scalar(field: str, value: object, lo: float, hi: float) -> float:
    """A finite real number in ``[lo, hi]``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise WireError(Reason.BAD_SHAPE, field, f"{value!r} is not a real number")
    x = float(value)
    if not np.isfinite(x):
        raise WireError(Reason.NOT_FINITE, field, f"{x!r} is not finite")
    if not lo <= x <= hi:
        raise WireError(Reason.OUT_OF_RANGE, field, f"{x!r} outside [{lo}, {hi}]")
    return x


def as_float_array(field: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """Copy ``value`` to a read-only C-contiguous float64 array of exactly ``shape``."""
    try:
        a = np.array(value, dtype=np.float64, copy=True, order="C")
    except (TypeError, ValueError) as exc:
        raise WireError(Reason.BAD_SHAPE, field, f"not convertible to float64 ({exc})") from None
    if a.shape != shape:
        raise WireError(Reason.BAD_SHAPE, field, f"shape {a.shape}, expected {shape}")
    a.flags.writeable = False
    return a


def as_uint_array(field: str, value: object, shape: tuple[int, ...], dtype: type, hi: int) -> np.ndarray:
    """Copy integer ``value`` to a read-only array of unsigned ``dtype`` and ``shape``; refuse <0 or >hi.

    A numpy array must have an integer dtype; a Python sequence must hold ints (not bools, not floats:
    ``np.asarray`` would turn ``[2**64 - 1, 1]`` into float64 and lose the id).
    """
    if isinstance(value, np.ndarray):
        shown = a = value
        if a.shape != shape:
            raise WireError(Reason.BAD_SHAPE, field, f"shape {a.shape}, expected {shape}")
        if a.dtype.kind not in "iu":
            raise WireError(Reason.BAD_SHAPE, field, f"dtype {a.dtype} is not an integer type")
        bad = (a < 0) | (a > hi) if a.dtype.kind == "i" else a > hi
    else:
        try:
            shown = np.array(value, dtype=object)
        except (TypeError, ValueError) as exc:
            raise WireError(Reason.BAD_SHAPE, field, f"not an integer sequence ({exc})") from None
        if shown.shape != shape:
            raise WireError(Reason.BAD_SHAPE, field, f"shape {shown.shape}, expected {shape}")
        flat = shown.ravel().tolist()
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) for v in flat):
            raise WireError(Reason.BAD_SHAPE, field, "not all integers")
        ok = [0 <= int(v) <= hi for v in flat]
        bad = ~np.array(ok, dtype=bool).reshape(shape)
        a = np.array([int(v) if good else 0 for v, good in zip(flat, ok, strict=True)], dtype=dtype)
        a = a.reshape(shape)
    if bad.any():
        i = first_index(bad)
        raise WireError(Reason.OUT_OF_RANGE, where(field, i), f"{shown[i]!r} outside [0, {hi}]")
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.flags.writeable = False
    return out


def as_bool_array(field: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """Copy ``value`` to a read-only bool array of ``shape`` (bool or 0/1 integers only)."""
    a = np.asarray(value)
    if a.shape != shape:
        raise WireError(Reason.BAD_SHAPE, field, f"shape {a.shape}, expected {shape}")
    if a.dtype != np.bool_:
        if a.dtype.kind not in "iu" and a.size:
            raise WireError(Reason.BAD_SHAPE, field, f"dtype {a.dtype} is not bool")
        if a.size and ((a != 0) & (a != 1)).any():
            raise WireError(Reason.OUT_OF_RANGE, field, "integer flags must be 0 or 1")
    out = np.array(a, dtype=np.bool_, copy=True)
    out.flags.writeable = False
    return out


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only C-contiguous copy (or view when already so) of ``a``."""
    out = np.ascontiguousarray(a)
    if out.flags.writeable:
        out.flags.writeable = False
    return out
