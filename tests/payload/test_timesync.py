"""The autopilot-clock -> detection-clock mapping: SYSTEM_TIME, TIMESYNC, boot; reboots, jumps, wraps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payload.adapters.timesync import ClockMapper

UNIX_AT_BOOT = 1_700_000_000.123456  # what the autopilot's UNIX clock read at its boot


def system_time(t_boot_s: float, unix_at_boot: float = UNIX_AT_BOOT) -> tuple[int, int]:
    """(time_unix_usec, time_boot_ms) as an autopilot stamps them at boot time ``t_boot_s``
    (millis() truncates; the UNIX clock has microseconds)."""
    return int(round((unix_at_boot + t_boot_s) * 1e6)), int(t_boot_s * 1e3)


def test_system_time_maps_boot_stamps_within_a_millisecond() -> None:
    rng = np.random.default_rng(20)
    m = ClockMapper()
    assert m.map_boot_ms(500) is None and m.counters["unmapped"] == 1
    for t in np.sort(rng.uniform(1.0, 60.0, 40)):
        assert m.on_system_time(*system_time(float(t))) is None
    assert m.synced and m.counters["system_time_samples"] == 40 and m.epoch == 0
    for t in np.sort(rng.uniform(60.0, 90.0, 200)):  # pose messages in arrival order, after the last sync
        ms = int(t * 1e3)  # stamped at true boot time t
        mapped = m.map_boot_ms(ms)
        assert abs(mapped - (UNIX_AT_BOOT + t)) < 2e-3
    assert abs(m.offset_s - UNIX_AT_BOOT) < 1e-3


def test_system_time_without_unix_time_is_refused() -> None:
    m = ClockMapper()
    assert m.on_system_time(0, 1000) == "no_unix_time"
    assert m.on_system_time(int(5e6 * 1e6), 2000) == "unix_time_implausible"  # 1970 + 58 days
    assert not m.synced
    assert m.counters["system_time_refused_no_unix_time"] == 1
    assert m.counters["system_time_refused_unix_time_implausible"] == 1


def test_reboot_forgets_the_offset_until_the_next_system_time() -> None:
    m = ClockMapper()
    for t in range(1, 50):
        m.on_system_time(*system_time(float(t)))
    assert m.map_boot_ms(49_500) == pytest.approx(UNIX_AT_BOOT + 49.5, abs=2e-3)
    # the autopilot rebooted 20 s later: its boot clock restarts, its UNIX clock goes on
    new_boot = UNIX_AT_BOOT + 69.5
    assert m.map_boot_ms(1_000) is None  # this stamp reveals the reboot
    assert m.counters["reboots"] == 1 and m.epoch == 1 and not m.synced
    assert m.map_boot_ms(1_100) is None
    assert m.on_system_time(*system_time(1.2, new_boot)) is None
    assert m.map_boot_ms(1_300) == pytest.approx(new_boot + 1.3, abs=2e-3)
    assert m.counters["reboots"] == 1


def test_small_backward_steps_are_reordering_not_a_reboot() -> None:
    m = ClockMapper(reboot_tolerance_s=1.0)
    m.on_system_time(*system_time(10.0))
    assert m.map_boot_ms(10_000) is not None
    assert m.map_boot_ms(9_400) == pytest.approx(UNIX_AT_BOOT + 9.4, abs=2e-3)  # a late packet
    assert m.counters["reboots"] == 0 and m.epoch == 0


def test_offset_jump_needs_confirmation_and_bumps_the_epoch() -> None:
    m = ClockMapper(jump_tolerance_s=0.05)
    for t in range(1, 10):
        m.on_system_time(*system_time(float(t)))
    # a lone outlier is refused and the mapping stays
    assert m.on_system_time(*system_time(10.0, UNIX_AT_BOOT + 3.0)) == "offset_outlier"
    assert m.on_system_time(*system_time(11.0)) is None
    assert m.epoch == 0 and m.offset_s == pytest.approx(UNIX_AT_BOOT, abs=1e-3)
    # the autopilot's UNIX time was corrected by 2 s: two agreeing samples move the mapping
    assert m.on_system_time(*system_time(12.0, UNIX_AT_BOOT + 2.0)) == "offset_outlier"
    assert m.offset_s == pytest.approx(UNIX_AT_BOOT, abs=1e-3)
    assert m.on_system_time(*system_time(13.0, UNIX_AT_BOOT + 2.0)) is None
    assert m.epoch == 1 and m.counters["clock_jumps"] == 1
    assert m.map_boot_ms(13_500) == pytest.approx(UNIX_AT_BOOT + 2.0 + 13.5, abs=2e-3)
    assert m.counters["system_time_refused_offset_outlier"] == 2


def test_time_boot_ms_wrap_is_unwrapped() -> None:
    m = ClockMapper()
    wrap_s = 2**32 / 1000.0
    near = wrap_s - 0.5  # 49.7 days of uptime, half a second before the wrap
    m.on_system_time(int(round((UNIX_AT_BOOT + near) * 1e6)), int(near * 1e3))
    before = m.map_boot_ms(int(near * 1e3) + 200)
    after = m.map_boot_ms(300)  # 0.6 s later, after the uint32 wrap
    assert after - before == pytest.approx(0.6, abs=2e-3)
    assert m.counters["reboots"] == 0
    assert m.boot_seconds(400) == pytest.approx(wrap_s + 0.4)


def test_reboot_after_long_uptime_is_a_reboot_not_a_wrap() -> None:
    m = ClockMapper(source="boot")
    m.map_boot_ms(3_000_000_000)  # 34.7 days of uptime
    assert m.map_boot_ms(1_000) == pytest.approx(1.0)  # rebooted: 1 s since boot, not 49.7 days ahead
    assert m.counters["reboots"] == 1 and m.epoch == 1


def test_timesync_takes_the_shortest_round_trip() -> None:
    rng = np.random.default_rng(21)
    local_minus_boot = 1_700_000_500.25  # the companion's clock at the autopilot's boot
    m = ClockMapper(source="timesync", timesync_max_rtt_s=0.5, window=64)
    trips = []  # (rtt, offset error of that sample)
    for k in range(40):
        boot_at_reply = 5.0 + k
        up, down = rng.uniform(0.001, 0.05, 2)  # asymmetric path delays
        sent = local_minus_boot + boot_at_reply - up
        recv = local_minus_boot + boot_at_reply + down
        assert m.on_timesync(sent, recv, boot_at_reply) is None
        trips.append((up + down, (down - up) / 2))
    assert m.synced
    rtt, err = min(trips)
    assert m.offset_s - local_minus_boot == pytest.approx(err, abs=1e-6)  # the shortest trip's offset
    assert abs(err) <= rtt / 2
    assert m.on_timesync(100.0, 101.0, 50.0) == "rtt_too_long"
    assert m.on_timesync(100.0, 99.0, 50.0) == "rtt_negative"
    assert m.on_system_time(*system_time(60.0)) == "ignored"
    assert m.counters["timesync_samples"] == 40


def test_timesync_estimate_is_the_min_rtt_sample() -> None:
    m = ClockMapper(source="timesync")
    m.on_timesync(0.0, 0.040, 10.0)  # rtt 40 ms, offset -9.98
    m.on_timesync(1.0, 1.004, 11.0)  # rtt 4 ms, offset -9.998
    m.on_timesync(2.0, 2.030, 12.0)  # rtt 30 ms
    assert m.offset_s == pytest.approx(1.002 - 11.0)


def test_boot_source_is_the_identity_and_still_counts_reboots() -> None:
    m = ClockMapper(source="boot")
    assert m.synced and m.map_boot_ms(12_345) == pytest.approx(12.345)
    assert m.on_system_time(*system_time(13.0)) == "ignored"
    assert m.map_boot_ms(500) == pytest.approx(0.5)  # mapped, but a new epoch
    assert m.epoch == 1 and m.counters["reboots"] == 1


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"source": "gps"}, "source"), ({"window": 0}, "window"),
     ({"reboot_tolerance_s": 0.0}, "reboot_tolerance_s"),
     ({"jump_tolerance_s": math.nan}, "jump_tolerance_s"),
     ({"timesync_max_rtt_s": -1.0}, "timesync_max_rtt_s")],
)
def test_bad_configuration_is_refused(kwargs, field) -> None:
    with pytest.raises(ValueError, match=field):
        ClockMapper(**kwargs)


@pytest.mark.parametrize("ms", [-1, 2**32, 1.5, True])
def test_bad_time_boot_ms_is_refused(ms) -> None:
    with pytest.raises(ValueError, match="time_boot_ms"):
        ClockMapper().boot_seconds(ms)
