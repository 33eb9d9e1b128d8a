"""A listening ground control station for the ground link's integration tests (not a test module)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
from pymavlink import mavutil

from groundlink.alerts import AssembledText, StatusTextAssembler

WAIT_S = 30.0


class GcsListener:
    """A pymavlink GCS on udpin:127.0.0.1:<free port>; a thread reassembles every STATUSTEXT."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.asm = StatusTextAssembler(1.0)
        self.texts: list[AssembledText] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
            if m is None:
                continue
            got = self.asm.add(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text, m.id, m.chunk_seq,
                               time.monotonic())
            with self._cond:
                self.texts += got
                self._cond.notify_all()

    def wait_for(self, pred: Callable[[AssembledText], bool], timeout_s: float = WAIT_S) -> AssembledText:
        """The first text heard for which ``pred`` holds, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                hit = [t for t in self.texts if pred(t)]
                if hit:
                    return hit[0]
                left = deadline - time.monotonic()
                if left <= 0:
                    got = [t.text for t in self.texts]
                    raise AssertionError(f"GCS: no such STATUSTEXT in {timeout_s} s; got {got}")
                self._cond.wait(left)

    def snapshot(self) -> list[AssembledText]:
        with self._cond:
            return list(self.texts)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()
