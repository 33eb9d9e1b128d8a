"""Logging of the onboard process: stdout, one line per event; journal priorities under systemd.

Under systemd (``JOURNAL_STREAM`` set, stdout connected to the journal) each line starts with the
syslog priority ``<N>`` (sd-daemon(3)), which journald strips and stores, so ``journalctl -p
warning`` shows the warnings; the journal adds the timestamp. From a shell, lines read
``HH:MM:SS.mmm LEVEL message``.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

LOGGER_NAME = "payload.app"
ROOT_NAME = "payload"  # the adapters log under it too (payload.mavlink)
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class _JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prio = _PRIORITY.get(record.levelno, 6)
        return f"<{prio}>" + super().format(record).replace("\n", " | ")


def setup_logging(level: str = "info", stream: TextIO | None = None) -> logging.Logger:
    """The process logger at ``level`` (debug/info/warning/error), writing lines to ``stream``
    (default stdout), flushed per line; the handler sits on the ``payload`` logger, so every module
    of the package (the MAVLink link's ``payload.mavlink``) logs the same way."""
    logger = logging.getLogger(ROOT_NAME)
    logger.handlers.clear()
    logger.propagate = False
    handler = logging.StreamHandler(stream if stream is not None else sys.stdout)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(_JournalFormatter("%(message)s"))
    else:
        fmt = "%(asctime)s.%(msecs)03d %(levelname)s %(message)s"
        handler.setFormatter(logging.Formatter(fmt, "%H:%M:%S"))
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    return logging.getLogger(LOGGER_NAME)
