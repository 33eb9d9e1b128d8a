"""payload.adapters.boot_counter: one number per start, later than every earlier start's."""

from __future__ import annotations

import os
import stat

import pytest

from payload.adapters import boot_counter
from payload.adapters.boot_counter import BootCounterError, clock_boot, later_boot, next_boot
from payload.tracking.ids import MAX_BOOT

T0 = 1_797_130_000.25


@pytest.fixture
def clock(monkeypatch):
    """A settable wall clock for the counter."""
    now = {"t": T0}
    monkeypatch.setattr(boot_counter.time, "time", lambda: now["t"])
    return now


def test_fast_starts_count_on_from_the_clock(tmp_path, clock) -> None:
    state = tmp_path / "state"
    boots = [next_boot(state)[0] for _ in range(4)]
    c = clock_boot(T0)
    assert boots == [c, c + 1, c + 2, c + 3]
    assert (state / "boot").read_text() == f"{c + 3}\n"
    assert sorted(p.name for p in state.iterdir()) == ["boot"]


def test_the_clock_takes_over_when_it_is_later_and_the_counter_when_it_steps_back(tmp_path, clock) -> None:
    state = tmp_path / "state"
    first = next_boot(state)[0]
    clock["t"] += 3600.0
    assert next_boot(state)[0] == clock_boot(clock["t"])
    later = clock_boot(clock["t"])
    clock["t"] -= 7200.0  # set back by an hour past the first start
    assert next_boot(state)[0] == later + 1 and later + 1 != first


def test_the_file_lost_or_torn_never_gives_an_earlier_number(tmp_path, clock) -> None:
    state = tmp_path / "state"
    seen = []
    for _ in range(3):
        seen.append(next_boot(state)[0])
        clock["t"] += 0.2  # one UAV's starts are sequential and each takes > 0.1 s
    (state / "boot").unlink()
    seen.append(next_boot(state)[0])
    clock["t"] += 0.2
    (state / "boot").write_text("")
    boot, note = next_boot(state)
    seen.append(boot)
    assert "not a boot number" in note and "wall clock" in note
    assert len(set(seen)) == len(seen) and seen == sorted(seen)


def test_an_unwritable_state_directory_refuses_the_start(tmp_path, clock) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(BootCounterError, match=r"cannot write .*refusing to start"):
        next_boot(blocker / "state")


def test_no_state_directory_numbers_by_the_clock_and_says_so(clock) -> None:
    boot, note = next_boot(None)
    assert boot == clock_boot(T0) and "wall clock" in note


def test_serial_order_wraps() -> None:
    assert later_boot(MAX_BOOT, 0) == 0 and later_boot(0, MAX_BOOT) == 0
    assert later_boot(5, 7) == 7 and later_boot(7, 5) == 7
    assert later_boot((MAX_BOOT + 1) & MAX_BOOT, 3) == 3


def test_the_number_is_synced_to_disk_file_and_rename_both(tmp_path, clock, monkeypatch) -> None:
    """The file's contents and the directory entry of its rename are fsynced before the number is used
    (a power cut right after a start must not bring back the previous number)."""
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(boot_counter.os, "fsync", fsync)
    next_boot(tmp_path / "state")
    assert synced == ["file", "dir"]
