"""Wire schema (payload.wire) and key space (payload.keys): layout, round trips, refusals, fuzz."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payload import keys, wire
from payload.wire import Reason, WireError
from payload.wire.detections import DETECTION_DTYPE
from payload.wire.header import HEADER_DTYPE
from payload.wire.tracks import TRACK_DTYPE

SETTINGS = settings(
    derandomize=True, deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
FUZZ = settings(
    derandomize=True, deadline=None, max_examples=400, suppress_health_check=[HealthCheck.too_slow]
)


# ---------------------------------------------------------------- builders


def make_detections(n: int, seed: int = 1, *, ids: bool = True, snr: bool = True, uav_id: int = 3):
    rng = np.random.default_rng(seed)
    return wire.DetectionBatch(
        uav_id=uav_id,
        sensor_id=int(rng.integers(0, 2**16)),
        seq=int(rng.integers(0, 2**32)),
        t_s=float(rng.uniform(0, 1e5)),
        range_m=rng.uniform(1.0, 5000.0, n),
        azimuth_rad=rng.uniform(-np.pi, np.pi, n),
        elevation_rad=rng.uniform(-np.pi / 2, np.pi / 2, n),
        sigma_range_m=rng.uniform(0.1, 20.0, n),
        sigma_azimuth_rad=rng.uniform(1e-4, 1e-2, n),
        sigma_elevation_rad=rng.uniform(1e-4, 1e-2, n),
        detection_id=rng.integers(0, 2**32, n, dtype=np.uint64) if ids else None,
        snr_db=rng.uniform(-20.0, 60.0, n) if snr else None,
    )


def random_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 6, 6) SPD matrices with mixed scales (m^2 against (m/s^2)^2), some nearly singular."""
    A = rng.normal(size=(n, 6, 6)) * rng.uniform(0.01, 30.0, size=(n, 6, 1))
    P = A @ np.swapaxes(A, 1, 2)
    return P + 1e-6 * np.eye(6)


def make_tracks(n: int, seed: int = 2, *, kind: str = "local", uav_id: int = 5):
    rng = np.random.default_rng(seed)
    t_s = float(rng.uniform(10.0, 1e5))
    contributors = None
    if kind == "fused":
        high = rng.integers(0, 2, n, dtype=np.uint64) << np.uint64(63)
        contributors = rng.integers(1, 2**63, n, dtype=np.uint64) | high
    return wire.TrackBatch(
        uav_id=uav_id,
        kind=kind,
        t_s=t_s,
        seq=int(rng.integers(0, 2**32)),
        track_id=rng.choice(2**40, n, replace=False).astype(np.uint64) * np.uint64(2**23) + np.uint64(7),
        state=rng.normal(size=(n, 6)) * np.array([3000, 20, 2, 3000, 20, 2]),
        covariance=random_covariances(rng, n),
        t_update_s=t_s - rng.uniform(0, 5.0, n),
        age_s=rng.uniform(0, 1000, n),
        n_updates=rng.integers(0, 2**32, n, dtype=np.uint64),
        n_misses=rng.integers(0, 2**16, n),
        confirmed=rng.integers(0, 2, n).astype(bool),
        coasting=rng.integers(0, 2, n).astype(bool),
        contributors=contributors,
    )


def make_alert(**over):
    fields = dict(
        track_id=42,
        t_s=12.5,
        behaviour="weaving",
        level="worrying",
        lat_deg=51.35,
        lon_deg=-1.99,
        text="track 42: weaving through traffic",
        seq=7,
    )
    fields.update(over)
    return wire.Alert(**fields)


def assert_same_detections(a: wire.DetectionBatch, b: wire.DetectionBatch) -> None:
    for name in ("uav_id", "sensor_id", "seq", "t_s"):
        assert getattr(a, name) == getattr(b, name), name
    for name in (
        "range_m",
        "azimuth_rad",
        "elevation_rad",
        "sigma_range_m",
        "sigma_azimuth_rad",
        "sigma_elevation_rad",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("detection_id", "snr_db"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)


def assert_same_tracks(a: wire.TrackBatch, b: wire.TrackBatch) -> None:
    for name in ("uav_id", "kind", "seq", "t_s"):
        assert getattr(a, name) == getattr(b, name), name
    for name in (
        "track_id",
        "state",
        "covariance",
        "t_update_s",
        "age_s",
        "n_updates",
        "n_misses",
        "confirmed",
        "coasting",
        "contributors",
    ):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def refused(data, reason: Reason, field_part: str | None = None, decoder=wire.decode) -> WireError:
    with pytest.raises(WireError) as info:
        decoder(data)
    assert info.value.reason == reason, str(info.value)
    if field_part is not None:
        assert field_part in info.value.field, str(info.value)
    return info.value


def patch_header(data: bytes, **fields) -> bytes:
    h = np.frombuffer(data[: HEADER_DTYPE.itemsize], dtype=HEADER_DTYPE).copy()
    for k, v in fields.items():
        h[0][k] = v
    return h.tobytes() + data[HEADER_DTYPE.itemsize :]


def patch_record(data: bytes, dtype: np.dtype, index: int, name: str, value, sub=None) -> bytes:
    recs = np.frombuffer(data, dtype=dtype, offset=HEADER_DTYPE.itemsize).copy()
    if sub is None:
        recs[index][name] = value
    else:
        recs[name][index][sub] = value
    return data[: HEADER_DTYPE.itemsize] + recs.tobytes()


# ---------------------------------------------------------------- layout and sizes


def test_sizes_per_record_measured_from_encodings():
    det_sizes = [len(wire.encode(make_detections(n))) for n in range(6)]
    trk_sizes = [len(wire.encode(make_tracks(n))) for n in range(6)]
    assert np.all(np.diff(det_sizes) == wire.DETECTION_RECORD_SIZE)
    assert np.all(np.diff(trk_sizes) == wire.TRACK_RECORD_SIZE)
    assert det_sizes[0] == wire.DETECTION_HEADER_SIZE and trk_sizes[0] == wire.TRACK_HEADER_SIZE
    # The figures the module docs and the report state.
    assert (wire.DETECTION_HEADER_SIZE, wire.DETECTION_RECORD_SIZE, wire.TRACK_RECORD_SIZE) == (28, 56, 256)
    assert len(wire.encode(make_tracks(1000))) == 28 + 256 * 1000


def test_binary_layout_matches_an_independent_struct_encoding():
    """The documented byte layout, rebuilt with struct (not numpy), equals the encoder's output."""
    d = make_detections(3, seed=9)
    expect = struct.pack("<4sHBBIHHId", b"GWAT", 1, 1, 0x03, 3, d.uav_id, d.sensor_id, d.seq, d.t_s)
    for i in range(3):
        expect += struct.pack(
            "<6dIf",
            d.range_m[i],
            d.azimuth_rad[i],
            d.elevation_rad[i],
            d.sigma_range_m[i],
            d.sigma_azimuth_rad[i],
            d.sigma_elevation_rad[i],
            int(d.detection_id[i]),
            float(d.snr_db[i]),
        )
    assert wire.encode(d) == expect

    t = make_tracks(2, seed=4, kind="fused")
    expect = struct.pack("<4sHBBIHHId", b"GWAT", 1, 2, 0, 2, t.uav_id, 1, t.seq, t.t_s)
    iu = np.triu_indices(6)
    for i in range(2):
        status = int(t.confirmed[i]) | 2 * int(t.coasting[i])
        expect += struct.pack(
            "<Qd6d21ddQIHBB",
            int(t.track_id[i]),
            t.t_update_s[i],
            *t.state[i],
            *t.covariance[i][iu],
            t.age_s[i],
            int(t.contributors[i]),
            int(t.n_updates[i]),
            int(t.n_misses[i]),
            status,
            0,
        )
    assert wire.encode(t) == expect


# ---------------------------------------------------------------- round trips


@SETTINGS
@given(
    n=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    ids=st.booleans(),
    snr=st.booleans(),
    uav_id=st.integers(1, 64),
)
def test_detection_round_trip(n, seed, ids, snr, uav_id):
    d = make_detections(n, seed, ids=ids, snr=snr, uav_id=uav_id)
    data = wire.encode(d)
    for form in (data, bytearray(data), memoryview(data)):
        back = wire.decode(form)
        assert isinstance(back, wire.DetectionBatch)
        assert_same_detections(d, back)
    assert wire.encode(back) == data


@SETTINGS
@given(
    r=st.lists(st.floats(1e-6, 1e6), min_size=1, max_size=8),
    az=st.floats(-math.pi, math.pi),
    el=st.floats(-math.pi / 2, math.pi / 2),
    t_s=st.floats(0, 1e11),
)
def test_detection_round_trip_at_the_range_limits(r, az, el, t_s):
    n = len(r)
    d = wire.DetectionBatch(
        uav_id=64,
        t_s=t_s,
        range_m=r,
        azimuth_rad=[az] * n,
        elevation_rad=[el] * n,
        sigma_range_m=[1e5] * n,
        sigma_azimuth_rad=[math.pi] * n,
        sigma_elevation_rad=[1e-300] * n,
    )
    assert_same_detections(d, wire.decode_detection_batch(wire.encode(d)))


@SETTINGS
@given(
    n=st.integers(0, 30),
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(["local", "fused"]),
    uav_id=st.integers(1, 64),
)
def test_track_round_trip(n, seed, kind, uav_id):
    t = make_tracks(n, seed, kind=kind, uav_id=uav_id)
    data = wire.encode(t)
    back = wire.decode(data, expect=wire.TrackBatch)
    assert_same_tracks(t, back)
    assert wire.encode(back) == data
    np.testing.assert_array_equal(back.covariance, np.swapaxes(back.covariance, 1, 2))


def test_local_tracks_default_quality_fields_and_own_contributor_bit():
    rng = np.random.default_rng(3)
    t = wire.TrackBatch(
        uav_id=7,
        kind="local",
        t_s=4.0,
        track_id=[1, 2**64 - 1],
        state=np.zeros((2, 6)),
        covariance=random_covariances(rng, 2),
    )
    back = wire.decode(wire.encode(t))
    np.testing.assert_array_equal(back.contributors, [1 << 6, 1 << 6])
    np.testing.assert_array_equal(back.t_update_s, [4.0, 4.0])
    np.testing.assert_array_equal(back.track_id, np.array([1, 2**64 - 1], dtype=np.uint64))
    assert back.confirmed.all() and not back.coasting.any()
    assert wire.uav_bit(7) == 1 << 6 and wire.uav_bit(64) == 1 << 63


def test_decoded_arrays_are_read_only():
    back = wire.decode(wire.encode(make_tracks(3)))
    with pytest.raises(ValueError):
        back.state[0, 0] = 1.0
    with pytest.raises(ValueError):
        back.covariance[0, 0, 0] = 1.0
    d = wire.decode(wire.encode(make_detections(2)))
    with pytest.raises(ValueError):
        d.range_m[0] = 1.0


def test_encoder_keeps_its_own_copy_of_input_arrays():
    r = np.array([10.0, 20.0])
    d = wire.DetectionBatch(
        uav_id=1,
        t_s=0.0,
        range_m=r,
        azimuth_rad=[0, 0],
        elevation_rad=[0, 0],
        sigma_range_m=[1, 1],
        sigma_azimuth_rad=[0.1, 0.1],
        sigma_elevation_rad=[0.1, 0.1],
    )
    r[0] = -5.0
    assert d.range_m[0] == 10.0


@SETTINGS
@given(
    track_id=st.integers(0, 2**64 - 1),
    t_s=st.floats(0, 1e11),
    behaviour=st.from_regex(r"[A-Za-z0-9_.-]{1,64}", fullmatch=True),
    level=st.sampled_from(wire.LEVELS),
    lat=st.floats(-90, 90),
    lon=st.floats(-180, 180),
    text=st.text(
        st.characters(exclude_categories=("Cc", "Cs"), exclude_characters="\u2028\u2029"),
        min_size=1,
        max_size=200,
    ),
    seq=st.integers(0, 2**63 - 1),
)
def test_alert_round_trip(track_id, t_s, behaviour, level, lat, lon, text, seq):
    a = wire.Alert(
        track_id=track_id,
        t_s=t_s,
        behaviour=behaviour,
        level=level,
        lat_deg=lat,
        lon_deg=lon,
        text=text,
        seq=seq,
    )
    data = wire.encode(a)
    assert wire.decode(data) == a
    obj = json.loads(data)
    assert obj["type"] == "alert" and obj["v"] == 1 and obj["level"] == level


# ---------------------------------------------------------------- binary refusals


def test_truncated_messages_refused_at_every_length():
    for data in (wire.encode(make_detections(3)), wire.encode(make_tracks(2))):
        for cut in range(len(data)):
            refused(data[:cut], Reason.TRUNCATED)


def test_trailing_bytes_refused():
    refused(wire.encode(make_tracks(2)) + b"\x00", Reason.TRAILING_BYTES)
    refused(wire.encode(make_detections(2)) + b"\x00" * 56, Reason.TRAILING_BYTES)


def test_wrong_magic_version_and_type_refused():
    data = wire.encode(make_detections(2))
    refused(b"GWAX" + data[4:], Reason.BAD_MAGIC, "magic")
    refused(b"\x00" * len(data), Reason.BAD_MAGIC)
    refused(patch_header(data, version=2), Reason.BAD_VERSION, "version")
    refused(patch_header(data, version=0), Reason.BAD_VERSION)
    refused(patch_header(data, msg_type=9), Reason.BAD_TYPE, "msg_type")
    # a detection batch where a track batch is expected, and a typed decoder given the other type
    refused(data, Reason.BAD_TYPE, decoder=lambda b: wire.decode(b, expect=wire.TrackBatch))
    refused(data, Reason.BAD_TYPE, decoder=wire.decode_track_batch)
    refused(
        wire.encode(make_alert()), Reason.BAD_TYPE, decoder=lambda b: wire.decode(b, expect=wire.TrackBatch)
    )


def test_bad_and_huge_counts_refused():
    data = wire.encode(make_tracks(3))
    refused(patch_header(data, count=4), Reason.TRUNCATED)
    refused(patch_header(data, count=2), Reason.TRAILING_BYTES)
    refused(patch_header(data, count=2**32 - 1), Reason.TOO_MANY_RECORDS, "count")
    refused(patch_header(data, count=wire.MAX_TRACKS + 1), Reason.TOO_MANY_RECORDS)
    det = wire.encode(make_detections(1))
    refused(patch_header(det, count=wire.MAX_DETECTIONS + 1), Reason.TOO_MANY_RECORDS)


def test_memoryview_of_any_layout_is_read_as_its_bytes():
    data = wire.encode(make_tracks(2))
    as_words = memoryview(data[:28] + data[28:]).cast("B").cast("I")  # 4-byte items, same bytes
    assert_same_tracks(wire.decode(as_words), wire.decode(data))
    strided = memoryview(bytes(b for pair in zip(data, data, strict=True) for b in pair))[::2]
    assert_same_tracks(wire.decode(strided), wire.decode(data))


def test_not_bytes_refused():
    for junk in (None, "GWAT", 12, [1, 2], np.zeros(4)):
        refused(junk, Reason.NOT_BYTES)


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("range_m", np.nan, Reason.NOT_FINITE),
        ("range_m", np.inf, Reason.NOT_FINITE),
        ("range_m", -1.0, Reason.OUT_OF_RANGE),
        ("range_m", 0.0, Reason.OUT_OF_RANGE),
        ("range_m", 2e6, Reason.OUT_OF_RANGE),
        ("azimuth_rad", 3.1416, Reason.OUT_OF_RANGE),
        ("elevation_rad", -1.5709, Reason.OUT_OF_RANGE),
        ("elevation_rad", np.nan, Reason.NOT_FINITE),
        ("sigma_range_m", 0.0, Reason.OUT_OF_RANGE),
        ("sigma_azimuth_rad", -1e-3, Reason.OUT_OF_RANGE),
        ("sigma_elevation_rad", np.inf, Reason.NOT_FINITE),
        ("snr_db", np.float32(np.nan), Reason.NOT_FINITE),
        ("snr_db", 1e4, Reason.OUT_OF_RANGE),
    ],
)
def test_bad_detection_values_refused_with_field_and_index(name, value, reason):
    data = patch_record(wire.encode(make_detections(4)), DETECTION_DTYPE, 2, name, value)
    err = refused(data, reason, f"detections.{name}[2]")
    assert str(err).startswith(f"detections.{name}[2]")


def test_bad_detection_header_refused():
    data = wire.encode(make_detections(2))
    refused(patch_header(data, t_s=np.nan), Reason.NOT_FINITE, "t_s")
    refused(patch_header(data, t_s=-0.5), Reason.OUT_OF_RANGE, "t_s")
    refused(patch_header(data, uav_id=0), Reason.OUT_OF_RANGE, "uav_id")
    refused(patch_header(data, uav_id=65), Reason.OUT_OF_RANGE, "uav_id")
    refused(patch_header(data, flags=0x04), Reason.BAD_FLAGS, "flags")
    plain = wire.encode(make_detections(2, ids=False, snr=False))
    refused(patch_record(plain, DETECTION_DTYPE, 1, "detection_id", 5), Reason.BAD_FLAGS, "detection_id")
    refused(patch_record(plain, DETECTION_DTYPE, 0, "snr_db", -0.0), Reason.BAD_FLAGS, "snr_db")


@pytest.mark.parametrize(
    ("component", "value", "reason"),
    [
        (0, np.nan, Reason.NOT_FINITE),
        (4, -np.inf, Reason.NOT_FINITE),
        (3, 1e8, Reason.OUT_OF_RANGE),
        (1, 2e4, Reason.OUT_OF_RANGE),
    ],
)
def test_bad_track_state_refused(component, value, reason):
    data = patch_record(wire.encode(make_tracks(3)), TRACK_DTYPE, 1, "state", value, sub=component)
    err = refused(data, reason, "tracks.state[1")
    assert wire.STATE_NAMES[component] in err.field


def test_bad_track_covariance_refused():
    data = wire.encode(make_tracks(4, seed=11))
    # NaN anywhere in the triangle
    refused(patch_record(data, TRACK_DTYPE, 2, "cov_upper", np.nan, sub=5), Reason.NOT_FINITE, "covariance")
    # a non-positive variance: P[1,1] is upper-triangle element 6
    refused(
        patch_record(data, TRACK_DTYPE, 2, "cov_upper", 0.0, sub=6),
        Reason.NONPOSITIVE_VARIANCE,
        "covariance[2] (vx)",
    )
    refused(
        patch_record(data, TRACK_DTYPE, 3, "cov_upper", -4.0, sub=0),
        Reason.NONPOSITIVE_VARIANCE,
        "covariance[3] (x)",
    )
    # an indefinite matrix with a valid diagonal: |rho| slightly below 1 on three pairs, inconsistent signs
    upper = np.eye(6)[np.triu_indices(6)]
    P = np.eye(6)
    P[0, 1] = P[1, 0] = 0.9
    P[0, 2] = P[2, 0] = 0.9
    P[1, 2] = P[2, 1] = -0.9
    assert np.linalg.eigvalsh(P).min() < -0.5
    upper = P[np.triu_indices(6)]
    refused(patch_record(data, TRACK_DTYPE, 1, "cov_upper", upper), Reason.NOT_PSD, "covariance[1]")
    # a correlation beyond one
    P = np.eye(6)
    P[3, 4] = P[4, 3] = 1.5
    refused(
        patch_record(data, TRACK_DTYPE, 0, "cov_upper", P[np.triu_indices(6)]),
        Reason.NOT_PSD,
        "covariance[0]",
    )


def equicorrelated(a: float) -> np.ndarray:
    """(6, 6) covariance in mixed units whose correlation matrix (1 - a) I + a 11^T has eigenvalues
    1 - a (five times) and 1 + 5a: singular at a = -1/5, indefinite below."""
    C = (1.0 - a) * np.eye(6) + a * np.ones((6, 6))
    D = np.diag([30.0, 5.0, 0.1, 30.0, 5.0, 0.1])
    return D @ C @ D


def test_psd_tolerance_accepts_rounding_but_not_more():
    def batch(P):
        return wire.TrackBatch(
            uav_id=1, kind="local", t_s=1.0, track_id=[1], state=np.zeros((1, 6)), covariance=P[None]
        )

    for a in (-0.2, -0.2 - 1e-12):  # singular, and indefinite at rounding level: accepted
        assert len(wire.decode(wire.encode(batch(equicorrelated(a))))) == 1
    with pytest.raises(WireError) as info:  # min correlation eigenvalue -5e-6: refused
        batch(equicorrelated(-0.2 - 1e-6))
    assert info.value.reason == Reason.NOT_PSD
    assert "-5e-06" in str(info.value)


def test_asymmetric_covariance_refused_by_the_encoder():
    rng = np.random.default_rng(8)
    P = random_covariances(rng, 3)
    P[1, 0, 3] += 1e-3 * np.sqrt(P[1, 0, 0] * P[1, 3, 3])
    with pytest.raises(WireError) as info:
        wire.TrackBatch(
            uav_id=1, kind="local", t_s=1.0, track_id=[1, 2, 3], state=np.zeros((3, 6)), covariance=P
        )
    assert info.value.reason == Reason.ASYMMETRIC_COVARIANCE and info.value.field == "tracks.covariance[1]"


def test_bad_track_fields_refused_on_the_wire():
    data = wire.encode(make_tracks(3, seed=6))
    t = wire.decode(data)
    refused(patch_record(data, TRACK_DTYPE, 2, "track_id", int(t.track_id[0])), Reason.DUPLICATE_ID)
    refused(patch_record(data, TRACK_DTYPE, 1, "status", 0x04), Reason.BAD_FLAGS, "status[1]")
    refused(patch_record(data, TRACK_DTYPE, 1, "reserved", 1), Reason.BAD_FLAGS, "reserved[1]")
    refused(
        patch_record(data, TRACK_DTYPE, 0, "contributors", 1 << 9), Reason.BAD_CONTRIBUTORS, "contributors[0]"
    )
    refused(
        patch_record(data, TRACK_DTYPE, 0, "t_update_s", t.t_s + 1.0), Reason.OUT_OF_RANGE, "t_update_s[0]"
    )
    refused(patch_record(data, TRACK_DTYPE, 0, "t_update_s", -1.0), Reason.OUT_OF_RANGE, "t_update_s[0]")
    refused(patch_record(data, TRACK_DTYPE, 2, "age_s", np.nan), Reason.NOT_FINITE, "age_s[2]")
    refused(patch_header(data, aux=2), Reason.BAD_KIND, "kind")
    refused(patch_header(data, flags=1), Reason.BAD_FLAGS, "flags")
    fused = wire.encode(make_tracks(2, kind="fused"))
    refused(patch_record(fused, TRACK_DTYPE, 1, "contributors", 0), Reason.BAD_CONTRIBUTORS)


def test_encoder_side_refusals_name_the_field():
    good = dict(
        uav_id=1,
        t_s=0.0,
        range_m=[1.0],
        azimuth_rad=[0.0],
        elevation_rad=[0.0],
        sigma_range_m=[1.0],
        sigma_azimuth_rad=[0.1],
        sigma_elevation_rad=[0.1],
    )
    cases = [
        (dict(azimuth_rad=[0.0, 1.0]), Reason.BAD_SHAPE, "detections.azimuth_rad"),
        (dict(range_m=[[1.0]]), Reason.BAD_SHAPE, "detections.range_m"),
        (dict(uav_id=True), Reason.BAD_SHAPE, "detections.uav_id"),
        (dict(uav_id=99), Reason.OUT_OF_RANGE, "detections.uav_id"),
        (dict(seq=-1), Reason.OUT_OF_RANGE, "detections.seq"),
        (dict(detection_id=[-1]), Reason.OUT_OF_RANGE, "detections.detection_id[0]"),
        (dict(detection_id=[1.5]), Reason.BAD_SHAPE, "detections.detection_id"),
        (dict(snr_db=["loud"]), Reason.BAD_SHAPE, "detections.snr_db"),
        (dict(t_s=float("nan")), Reason.NOT_FINITE, "detections.t_s"),
    ]
    for over, reason, field in cases:
        with pytest.raises(WireError) as info:
            wire.DetectionBatch(**{**good, **over})
        assert (info.value.reason, info.value.field) == (reason, field), over
        assert isinstance(info.value, ValueError)
    rng = np.random.default_rng(1)
    tgood = dict(
        uav_id=1,
        kind="local",
        t_s=1.0,
        track_id=[1, 2],
        state=np.zeros((2, 6)),
        covariance=random_covariances(rng, 2),
    )
    tcases = [
        (dict(kind="global"), Reason.BAD_KIND, "tracks.kind"),
        (dict(track_id=[1, 1]), Reason.DUPLICATE_ID, "tracks.track_id"),
        (dict(track_id=[1, -2]), Reason.OUT_OF_RANGE, "tracks.track_id[1]"),
        (dict(track_id=np.array([1.0, 2.0])), Reason.BAD_SHAPE, "tracks.track_id"),
        (dict(state=np.zeros((2, 5))), Reason.BAD_SHAPE, "tracks.state"),
        (dict(covariance=np.zeros((2, 6))), Reason.BAD_SHAPE, "tracks.covariance"),
        (dict(contributors=[1, 3]), Reason.BAD_CONTRIBUTORS, "tracks.contributors[1]"),
        (dict(n_misses=[0, 2**16]), Reason.OUT_OF_RANGE, "tracks.n_misses[1]"),
        (dict(confirmed=[1, 2]), Reason.OUT_OF_RANGE, "tracks.confirmed"),
    ]
    for over, reason, field in tcases:
        with pytest.raises(WireError) as info:
            wire.TrackBatch(**{**tgood, **over})
        assert (info.value.reason, info.value.field) == (reason, field), over
    with pytest.raises(WireError) as info:
        wire.encode(object())
    assert info.value.reason == Reason.BAD_TYPE


# ---------------------------------------------------------------- alert refusals


def alert_obj(**over):
    obj = make_alert().to_dict()
    obj.update(over)
    return obj


def alert_bytes(obj) -> bytes:
    return json.dumps(obj).encode()


def test_alert_refusals():
    cases = [
        (b"{not json", Reason.BAD_JSON, "alert"),
        (b"{\xff\xfe}", Reason.BAD_JSON, "alert"),
        (b"[1, 2]", Reason.BAD_MAGIC, "header.magic"),  # not an object: not even an alert's first byte
        (alert_bytes(alert_obj(type="track")), Reason.BAD_TYPE, "alert.type"),
        (alert_bytes(alert_obj(v=2)), Reason.BAD_VERSION, "alert.v"),
        (alert_bytes(alert_obj(v=True)), Reason.BAD_VERSION, "alert.v"),
        (alert_bytes(alert_obj(extra=1)), Reason.BAD_FIELD, "alert.extra"),
        (
            alert_bytes({k: v for k, v in alert_obj().items() if k != "lat_deg"}),
            Reason.BAD_FIELD,
            "alert.lat_deg",
        ),
        (alert_bytes(alert_obj(track_id=True)), Reason.BAD_FIELD, "alert.track_id"),
        (alert_bytes(alert_obj(track_id=-1)), Reason.OUT_OF_RANGE, "alert.track_id"),
        (alert_bytes(alert_obj(track_id=2**64)), Reason.OUT_OF_RANGE, "alert.track_id"),
        (alert_bytes(alert_obj(seq=1.0)), Reason.BAD_FIELD, "alert.seq"),
        (alert_bytes(alert_obj(t_s="12")), Reason.BAD_FIELD, "alert.t_s"),
        (alert_bytes(alert_obj(t_s=-1)), Reason.OUT_OF_RANGE, "alert.t_s"),
        (alert_bytes(alert_obj(lat_deg=90.5)), Reason.OUT_OF_RANGE, "alert.lat_deg"),
        (alert_bytes(alert_obj(lon_deg=-181)), Reason.OUT_OF_RANGE, "alert.lon_deg"),
        (alert_bytes(alert_obj(level="alarming")), Reason.BAD_FIELD, "alert.level"),
        (alert_bytes(alert_obj(behaviour="a b")), Reason.BAD_TEXT, "alert.behaviour"),
        (alert_bytes(alert_obj(text="")), Reason.BAD_TEXT, "alert.text"),
        (alert_bytes(alert_obj(text="ok\x1b[2J")), Reason.BAD_TEXT, "alert.text"),
        (alert_bytes(alert_obj(text="x" * 501)), Reason.BAD_TEXT, "alert.text"),
        (alert_bytes(alert_obj(text="x" * 5000)), Reason.TOO_LARGE, "alert"),
        (alert_bytes(alert_obj(lat_deg=float("nan"))), Reason.NOT_FINITE, "alert"),
        (alert_bytes(alert_obj()).replace(b'"t_s": 12.5', b'"t_s": 1e999'), Reason.NOT_FINITE, "alert.t_s"),
        (alert_bytes(alert_obj())[:-1] + b', "seq": 8}', Reason.BAD_JSON, "alert.seq"),
        (b"{" + b"[" * 3000, Reason.BAD_JSON, "alert"),
    ]
    for data, reason, field in cases:
        with pytest.raises(WireError) as info:
            wire.decode(data)
        assert (info.value.reason, info.value.field) == (reason, field), (data[:60], str(info.value))
    with pytest.raises(WireError) as info:
        make_alert(level="calm")
    assert info.value.field == "alert.level"


# ---------------------------------------------------------------- fuzz: only WireError, ever


def decode_or_wire_error(data) -> object:
    try:
        return wire.decode(data)
    except WireError:
        return None


@FUZZ
@given(st.binary(max_size=600))
def test_fuzz_random_bytes(data):
    decode_or_wire_error(data)


@FUZZ
@given(st.sampled_from([b"GWAT\x01\x00\x01", b"GWAT\x01\x00\x02", b"{"]), st.binary(max_size=600))
def test_fuzz_random_bytes_behind_a_valid_prefix(prefix, tail):
    decode_or_wire_error(prefix + tail)


VALID = [
    wire.encode(make_detections(3)),
    wire.encode(make_tracks(2)),
    wire.encode(make_tracks(2, kind="fused")),
    wire.encode(make_alert()),
]


@FUZZ
@given(
    which=st.integers(0, len(VALID) - 1),
    edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6),
    cut=st.integers(0, 10**6),
)
def test_fuzz_mutated_valid_messages(which, edits, cut):
    data = bytearray(VALID[which])
    for pos, val in edits:
        data[pos % len(data)] = val
    msg = decode_or_wire_error(bytes(data[: max(1, len(data) - cut % 4)]))
    if msg is not None:  # whatever survives decoding must re-encode to a decodable message
        assert wire.decode(wire.encode(msg)) is not None


JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=20,
)


@FUZZ
@given(st.dictionaries(st.sampled_from(list(make_alert().to_dict()) + ["x"]), JSONISH, max_size=11))
def test_fuzz_alert_shaped_json(obj):
    base = make_alert().to_dict()
    base.update(obj)
    decode_or_wire_error(json.dumps(base).encode())


# ---------------------------------------------------------------- counters and keys


def test_refusals_counter_counts_each_reason():
    refusals = wire.Refusals()
    good = wire.encode(make_detections(1))
    inputs = [b"junk-junk", good[:-1], good[:-1], patch_header(good, version=3), good]
    out = [wire.decode_or_count(b, refusals, expect=wire.DetectionBatch) for b in inputs]
    assert [o is None for o in out] == [True, True, True, True, False]
    assert refusals == {"bad_magic": 1, "truncated": 2, "bad_version": 1}
    assert refusals.summary() == "bad_magic=1 bad_version=1 truncated=2"
    assert wire.Refusals().summary() == "none"
    try:
        keys.parse_key("groundwatch/a/uav/0/detections")
    except keys.KeySpaceError as err:
        assert refusals.note(err) == "bad_key"
    assert refusals["bad_key"] == 1


def test_key_builders_and_parser_agree():
    assert keys.detections_key("alpha", 3) == "groundwatch/alpha/uav/3/detections"
    assert keys.tracks_key("alpha", 64, "fused") == "groundwatch/alpha/uav/64/tracks/fused"
    assert keys.alerts_key("s-1") == "groundwatch/s-1/alerts"
    assert keys.alive_key("alpha", "payload", "uav3") == "groundwatch/alpha/alive/payload/uav3"
    for key, expect in [
        (keys.detections_key("alpha", 3), keys.ParsedKey("alpha", "detections", uav_id=3)),
        (
            keys.tracks_key("alpha", 12, "local"),
            keys.ParsedKey("alpha", "tracks", uav_id=12, track_kind="local"),
        ),
        (keys.alerts_key("alpha"), keys.ParsedKey("alpha", "alerts")),
        (
            keys.alive_key("alpha", "groundlink", "g_1"),
            keys.ParsedKey("alpha", "alive", role="groundlink", ident="g_1"),
        ),
    ]:
        assert keys.parse_key(key) == expect
    assert keys.all_tracks_expr("alpha", "local") == "groundwatch/alpha/uav/*/tracks/local"
    assert keys.all_tracks_expr("alpha") == "groundwatch/alpha/uav/*/tracks/*"
    assert keys.alive_expr("alpha") == "groundwatch/alpha/alive/*/*"
    assert keys.alive_expr("alpha", "payload") == "groundwatch/alpha/alive/payload/*"
    assert keys.all_detections_expr("alpha") == "groundwatch/alpha/uav/*/detections"


@pytest.mark.parametrize(
    "key",
    [
        "",
        "groundwatch",
        "groundwatch/alpha",
        "other/alpha/alerts",
        "groundwatch/Alpha/alerts",
        "groundwatch/alpha/alerts/x",
        "groundwatch/alpha/uav/0/detections",
        "groundwatch/alpha/uav/65/detections",
        "groundwatch/alpha/uav/03/detections",
        "groundwatch/alpha/uav/x/detections",
        "groundwatch/alpha/uav/3/tracks/global",
        "groundwatch/alpha/uav/3/tracks",
        "groundwatch/alpha/uav/*/detections",
        "groundwatch/alpha/alive/payload",
        "groundwatch/alpha/alive/9x/a",
        "groundwatch/alpha/alive/payload/a b",
        "groundwatch/alpha/alive/payload/a/b",
        "groundwatch/alpha//alerts",
        "groundwatch/" + "a" * 600,
    ],
)
def test_parse_key_refuses_malformed(key):
    with pytest.raises(keys.KeySpaceError) as info:
        keys.parse_key(key)
    assert info.value.reason == "bad_key" and isinstance(info.value, ValueError)


def test_key_builders_refuse_bad_segments():
    for call in (
        lambda: keys.detections_key("alpha", 0),
        lambda: keys.detections_key("a/b", 1),
        lambda: keys.tracks_key("alpha", 1, "both"),
        lambda: keys.alive_key("alpha", "payload", "x*"),
        lambda: keys.alive_key("alpha", "", "x"),
        lambda: keys.detections_key("alpha", True),
    ):
        with pytest.raises(keys.KeySpaceError):
            call()


def test_check_source_refuses_messages_on_foreign_keys():
    refusals = wire.Refusals()
    t = make_tracks(1, uav_id=5)
    assert wire.source_matches(keys.parse_key(keys.tracks_key("s", 5, "local")), t, refusals)
    assert not wire.source_matches(keys.parse_key(keys.tracks_key("s", 6, "local")), t, refusals)
    assert not wire.source_matches(keys.parse_key(keys.tracks_key("s", 5, "fused")), t, refusals)
    assert not wire.source_matches(keys.parse_key(keys.detections_key("s", 5)), t, refusals)
    assert not wire.source_matches(
        keys.parse_key(keys.tracks_key("s", 3, "local")), make_detections(1), refusals
    )
    assert wire.source_matches(keys.parse_key(keys.alerts_key("s")), make_alert(), refusals)
    assert not wire.source_matches(
        keys.parse_key(keys.alive_key("s", "payload", "x")), make_alert(), refusals
    )
    assert refusals == {"key_mismatch": 5}
