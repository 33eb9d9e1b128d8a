"""systemd's service notification protocol (sd_notify(3)), spoken directly: a few datagrams, no dependency.

With ``Type=notify`` systemd passes ``NOTIFY_SOCKET`` (a filesystem path, or ``@name`` for the
abstract namespace) and, with ``WatchdogSec=``, ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``). The
process sends newline-separated ``KEY=VALUE`` assignments in one ``AF_UNIX`` ``SOCK_DGRAM``
datagram: ``READY=1`` once serving, ``WATCHDOG=1`` at least every ``WATCHDOG_USEC`` (here every
half of it, as sd_watchdog_enabled(3) advises), ``STATUS=...`` a one-line status for
``systemctl status``, ``STOPPING=1`` on shutdown. Without ``NOTIFY_SOCKET`` every call is a no-op,
so the process runs the same from a shell. Send errors are counted, never raised: a notification
must not take the service down.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """Sends sd_notify datagrams to ``NOTIFY_SOCKET`` (from ``env``, default ``os.environ``)."""

    def __init__(self, env: Mapping[str, str] | None = None):
        env = os.environ if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = None
        if path.startswith("@"):
            self.address = "\0" + path[1:]
        elif path.startswith("/"):
            self.address = path
        self.errors = 0
        self.sent = 0
        self.watchdog_interval_s: float | None = None
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 2e6
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        """Whether a notification socket was given."""
        return self.address is not None

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=VALUE`` lines (keys upper-cased, newlines in values replaced); True if sent."""
        if self.address is None:
            return False
        text = "\n".join(f"{k.upper()}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(text.encode("utf-8", "replace"), self.address)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        """``READY=1`` (and ``STATUS``)."""
        return self.notify(ready=1, status=status) if status else self.notify(ready=1)

    def watchdog(self) -> bool:
        """``WATCHDOG=1``."""
        return self.notify(watchdog=1)

    def status(self, text: str) -> bool:
        """``STATUS=text``."""
        return self.notify(status=text)

    def stopping(self, status: str = "stopping") -> bool:
        """``STOPPING=1`` and ``STATUS``."""
        return self.notify(stopping=1, status=status)

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
