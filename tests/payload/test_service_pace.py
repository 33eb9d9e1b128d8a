"""payload.adapters.service_pace: watchdog pings, status lines and the longest pass, on a fake clock."""

from __future__ import annotations

import logging

from payload.adapters.service_pace import ServicePace


class FakeNotifier:
    def __init__(self, watchdog_interval_s):
        self.watchdog_interval_s = watchdog_interval_s
        self.pings, self.statuses = 0, []

    def watchdog(self):
        self.pings += 1

    def status(self, text):
        self.statuses.append(text)


def test_watchdog_every_interval_status_every_status_interval_and_the_longest_pass():
    now = {"t": 100.0}
    n = FakeNotifier(2.0)
    pace = ServicePace(n, lambda: now["t"], 10.0, logging.getLogger("test"))
    pace.start()
    written, seen_max = [], []

    def line() -> str:
        seen_max.append(pace.loop_max_s)
        return "x" * 300

    for dt in [0.5] * 10 + [3.0] + [0.5] * 10:  # 100.5 .. 105.0, a 3 s stall to 108.0, then to 113.0
        now["t"] += dt
        if pace.tick(line):
            written.append((now["t"], pace.loop_max_s))
    assert n.statuses == ["x" * 200]  # one status line, cut to 200 characters for systemd
    assert written == [(110.0, 0.0)] and seen_max == [3.0]  # due at 110 s: the line shows the stall
    assert n.pings == 6  # 100.5, 102.5, 104.5, 108.0 (the stall delayed it), 110.0, 112.0
    assert pace.loop_max_s == 0.5


def test_no_watchdog_without_an_interval():
    n = FakeNotifier(None)
    pace = ServicePace(n, lambda: 0.0, 10.0, logging.getLogger("test"))
    assert pace.tick(lambda: "s") is False and n.pings == 0
