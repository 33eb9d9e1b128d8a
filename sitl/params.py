"""The emulated autopilot's small parameter set and its wire encoding (PARAM_VALUE / PARAM_SET).

ArduPilot names (SYSID_THISMAV, SRn_* stream rates of serial channels 0-2, MNT1_*, airspeed or
circle radius) and PX4 names (MAV_SYS_ID, MNT_MODE_IN/OUT, MAV_0_FORWARD, NAV_LOITER_RAD, ...).
Integer parameters travel in PARAM_VALUE's float ``param_value`` either cast to float (ArduPilot,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST) or with their 4 bytes copied into the float
(PX4, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); MAVSDK picks the decoding by autopilot.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from sitl._mavlink2 import mavlink
from sitl.flavours import ARDUPILOT_GROUPS, FIXED_WING, Flavour

_INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
_INT_RANGE = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 255),
    mavlink.MAV_PARAM_TYPE_INT8: (-128, 127),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mavlink.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}
ARDUPILOT_SERIAL_CHANNELS = 3  # SR0_ (TCP, SERIAL0), SR1_ (udpout), SR2_ (udpin)


@dataclass
class Param:
    """One parameter: ``name`` (<= 16 chars), ``value`` and MAV_PARAM_TYPE ``ptype``."""

    name: str
    value: float
    ptype: int

    @property
    def is_int(self) -> bool:
        return self.ptype in _INT_TYPES


class ParamStore:
    """Parameters in a fixed order (their PARAM_VALUE ``param_index``), with the flavour's encoding."""

    def __init__(self, params: list[Param], bytewise: bool):
        names = [p.name for p in params]
        for p in params:
            if not 0 < len(p.name) <= 16:
                raise ValueError(f"param name={p.name!r}: must be 1..16 characters")
        if len(set(names)) != len(names):
            raise ValueError(f"params: duplicate names {sorted({n for n in names if names.count(n) > 1})}")
        self._params = list(params)
        self._index = {p.name: i for i, p in enumerate(self._params)}
        self.bytewise = bool(bytewise)

    def __len__(self) -> int:
        return len(self._params)

    def __iter__(self):
        return iter(self._params)

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def get(self, name: str) -> Param | None:
        i = self._index.get(name)
        return None if i is None else self._params[i]

    def at(self, index: int) -> Param | None:
        return self._params[index] if 0 <= index < len(self._params) else None

    def encode(self, p: Param) -> float:
        """PARAM_VALUE ``param_value`` of ``p``."""
        if not p.is_int:
            return float(p.value)
        if self.bytewise:
            raw = struct.pack(_INT_TYPES[p.ptype], int(p.value)).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return float(int(p.value))

    def decode(self, wire_value: float, ptype: int) -> float:
        """Value carried by a PARAM_SET ``param_value`` of type ``ptype``."""
        if ptype not in _INT_TYPES:
            return float(wire_value)
        if self.bytewise:
            raw = struct.pack("<f", wire_value)[: struct.calcsize(_INT_TYPES[ptype])]
            return struct.unpack(_INT_TYPES[ptype], raw)[0]
        return int(round(wire_value))

    def set_from_wire(self, name: str, wire_value: float, ptype: int) -> Param | None:
        """Apply a PARAM_SET; returns the updated parameter, or None if ``name`` is unknown or the
        value is out of its type's range (the autopilot then leaves it unchanged)."""
        p = self.get(name)
        if p is None:
            return None
        value = self.decode(
            wire_value, ptype if ptype in _INT_TYPES or ptype == mavlink.MAV_PARAM_TYPE_REAL32 else p.ptype
        )
        if not math.isfinite(value):
            return None
        if p.is_int:
            lo, hi = _INT_RANGE[p.ptype]
            if not lo <= int(round(value)) <= hi:
                return None
            p.value = int(round(value))
        else:
            p.value = float(value)
        return p


def sr_param_name(channel: int, stream_id: int) -> str:
    """ArduPilot stream-rate parameter of a serial channel and stream group, e.g. SR0_POSITION."""
    return f"SR{channel}_{ARDUPILOT_GROUPS[stream_id][0]}"


def default_params(flavour: Flavour, frame: str, sysid: int) -> ParamStore:
    """The flavour's parameter set for a vehicle of ``frame`` with system id ``sysid``."""
    i16, i8, i32, f32 = (
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_INT32,
        mavlink.MAV_PARAM_TYPE_REAL32,
    )
    if flavour.param_bytewise:  # PX4
        params = [
            Param("MAV_SYS_ID", sysid, i32),
            Param("MAV_COMP_ID", 1, i32),
            Param("MAV_TYPE", flavour.vehicle_type(frame), i32),
            Param("SYS_AUTOSTART", 4003 if frame == FIXED_WING else 4001, i32),
            Param("MAV_0_MODE", 0, i32),
            Param("MAV_0_RATE", 0, i32),
            Param("MAV_0_FORWARD", 0, i32),
            Param("MNT_MODE_IN", 4, i32),
            Param("MNT_MODE_OUT", 0, i32),
            Param("MNT_RANGE_PITCH", 180.0, f32),
            Param("MNT_RANGE_YAW", 360.0, f32),
            Param("NAV_LOITER_RAD", 500.0, f32),
        ]
        params.append(
            Param("FW_AIRSPD_TRIM", 25.0, f32) if frame == FIXED_WING else Param("MPC_XY_CRUISE", 5.0, f32)
        )
        return ParamStore(params, bytewise=True)
    params = [
        Param("FORMAT_VERSION", 16 if frame == FIXED_WING else 120, i16),
        Param("SYSID_THISMAV", sysid, i16),
        Param("SYSID_MYGCS", 255, i16),
    ]
    for ch in range(ARDUPILOT_SERIAL_CHANNELS):
        params += [Param(sr_param_name(ch, sid), 0, i16) for sid in ARDUPILOT_GROUPS]
    params += [
        Param("MNT1_TYPE", 1, i8),
        Param("MNT1_DEFLT_MODE", 3, i8),
        Param("MNT1_PITCH_MIN", -90, i16),
        Param("MNT1_PITCH_MAX", 20, i16),
        Param("MNT1_YAW_MIN", -180, i16),
        Param("MNT1_YAW_MAX", 180, i16),
    ]
    if frame == FIXED_WING:
        params += [Param("AIRSPEED_CRUISE", 25.0, f32), Param("WP_LOITER_RAD", 500, i16)]
    else:
        params += [Param("CIRCLE_RADIUS", 50000.0, f32), Param("WPNAV_SPEED", 500.0, f32)]
    return ParamStore(params, bytewise=False)
