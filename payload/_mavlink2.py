"""MAVLink 2 for the payload: set ``MAVLINK20=1`` before pymavlink is imported (AUTOPILOTS.md).

pymavlink speaks MAVLink 1 unless ``MAVLINK20`` is in the environment when ``mavutil`` is first
imported, and message ids above 255 (GIMBAL_DEVICE_ATTITUDE_STATUS and the other gimbal messages)
only exist in MAVLink 2. Import this module before anything that imports pymavlink; if
``mavutil`` was already imported in MAVLink 1 mode, its dialect is reloaded here in MAVLink 2.
``mavlink`` is pymavlink's ardupilotmega v2.0 dialect (a superset of common.xml); ``mavutil`` is
pymavlink's connection module, in MAVLink 2 mode. Mirrors ``sitl/_mavlink2.py`` (payload must not
import sitl).
"""

from __future__ import annotations

import os
import sys

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

if "pymavlink.mavutil" in sys.modules and not mavutil.mavlink20():  # imported before us in MAVLink 1
    mavutil.set_dialect(os.environ.get("MAVLINK_DIALECT", "ardupilotmega"))

__all__ = ["mavlink", "mavutil"]
