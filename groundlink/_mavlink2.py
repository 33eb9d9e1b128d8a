"""MAVLink 2 for the ground link: set ``MAVLINK20=1`` before pymavlink is imported (AUTOPILOTS.md).

pymavlink speaks MAVLink 1 unless ``MAVLINK20`` is in the environment when ``mavutil`` is first
imported; STATUSTEXT's ``id`` / ``chunk_seq`` (the chunking of long alerts) are MAVLink 2 extension
fields, sent only in MAVLink 2 frames. Import this module before anything that imports pymavlink;
if ``mavutil`` was already imported in MAVLink 1 mode, its dialect is reloaded here in MAVLink 2.
``mavlink`` is pymavlink's ardupilotmega v2.0 dialect (a superset of common.xml). Mirrors
``payload/_mavlink2.py`` (groundlink must not import sitl; payload's is the same file).
"""

from __future__ import annotations

import os
import sys

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

if "pymavlink.mavutil" in sys.modules:  # imported before us, maybe in MAVLink 1 mode
    _mavutil = sys.modules["pymavlink.mavutil"]
    if not _mavutil.mavlink20():
        _mavutil.set_dialect(os.environ.get("MAVLINK_DIALECT", "ardupilotmega"))

__all__ = ["mavlink"]
