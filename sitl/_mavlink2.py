"""MAVLink 2 for the sitl: pymavlink in MAVLink 2 mode, from the one place that sets it up.

See ``payload/_mavlink2.py``: it sets ``MAVLINK20=1`` before pymavlink is imported (AUTOPILOTS.md)
and repairs a ``mavutil`` already imported in MAVLink 1 mode. Import this module before anything
that imports pymavlink.
"""

from __future__ import annotations

from payload._mavlink2 import mavlink, mavutil

__all__ = ["mavlink", "mavutil"]
