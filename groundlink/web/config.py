"""``[web]``: the operator view's configuration (documented in systemd/groundlink.example.toml).

The security rules are checked here, so a configuration that breaks them is refused at start with the
field and the reason: the view binds 127.0.0.1 by default; any other address needs TLS
(``tls_cert_file`` and ``tls_key_file``, readable PEM files) and at least one login (``users``, each
``{name, password_hash}``, groundlink.web.auth). With ``users`` the page asks for a login on the
loopback too; without (loopback only) it asks the operator's name before an acknowledgement.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from groundlink.web.auth import parse_hash
from payload.config import ConfigError, check_bool, check_number, check_str

__all__ = ["FoxgloveSection", "WebSection", "WebUser", "is_loopback"]

_NAME_RE = re.compile(r"[A-Za-z0-9_.@-]{1,64}")


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class WebUser:
    """One login: ``name`` (1-64 of ``[A-Za-z0-9_.@-]``) and its scrypt ``password_hash``."""

    name: str
    password_hash: str


def _pem_file(field: str, path: str, what: str) -> None:
    p = Path(path)
    try:
        head = p.read_bytes()[:4096]
    except OSError as exc:
        raise ConfigError(field, path, f"cannot read the {what}: {exc.strerror or exc}") from None
    if b"-----BEGIN " not in head:
        raise ConfigError(field, path, f"not a PEM {what}")


@dataclass(frozen=True)
class WebSection:
    """``[web]`` (module doc): ``enabled``; ``bind`` address and ``port`` (0: a free port, printed on
    the READY line); ``tls_cert_file``/``tls_key_file``; ``users``; ``session_timeout_s`` (wall, idle);
    ``tile_url`` (an XYZ tile server, ``{z}/{x}/{y}``; empty: the road network only, no internet) and
    ``tile_attribution``; ``trail_s`` (message s of trail drawn); ``update_interval_s`` (the least wall
    time between two picture updates to a page: the fused batches of every UAV at one time are sent
    as one); ``alerts_kept`` (the page's alert list); ``sensor_fov_deg`` ``[horizontal, vertical]`` and
    ``sensor_max_range_m`` (the footprint drawn for each UAV; a horizontal 360: all round, the ground disc
    within range); ``uav_telemetry_hz`` (the rate of
    GLOBAL_POSITION_INT and GIMBAL_DEVICE_ATTITUDE_STATUS asked of each UAV's autopilot link; 0: ask
    nothing, draw what comes)."""

    enabled: bool = False
    bind: str = "127.0.0.1"
    port: int = 8080
    tls_cert_file: str = ""
    tls_key_file: str = ""
    users: tuple[WebUser, ...] = ()
    session_timeout_s: float = 8 * 3600.0
    tile_url: str = ""
    tile_attribution: str = ""
    trail_s: float = 30.0
    update_interval_s: float = 0.25
    alerts_kept: int = 500
    sensor_fov_deg: tuple[float, float] = (30.0, 20.0)
    sensor_max_range_m: float = 5000.0
    uav_telemetry_hz: float = 1.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        check_bool("web.enabled", self.enabled)
        bind = check_str("web.bind", self.bind)
        if bind != "localhost":
            try:
                ipaddress.ip_address(bind)
            except ValueError:
                raise ConfigError("web.bind", bind, "must be an IP address (or localhost)") from None
        s(self, "port", check_number("web.port", self.port, 0, 65535, integer=True))
        for name in ("tls_cert_file", "tls_key_file", "tile_url", "tile_attribution"):
            check_str(f"web.{name}", getattr(self, name))
        if bool(self.tls_cert_file) != bool(self.tls_key_file):
            raise ConfigError("web.tls_key_file" if self.tls_cert_file else "web.tls_cert_file", "",
                              "TLS needs both web.tls_cert_file and web.tls_key_file")
        if self.tile_url and not (self.tile_url.startswith(("https://", "http://"))
                                  and all(k in self.tile_url for k in ("{z}", "{x}", "{y}"))):
            raise ConfigError("web.tile_url", self.tile_url, "must be an http(s) URL with {z}, {x} and {y}")
        s(self, "users", self._users(self.users))
        s(self, "session_timeout_s", check_number("web.session_timeout_s", self.session_timeout_s, 60.0,
                                                  30 * 86400.0))
        s(self, "trail_s", check_number("web.trail_s", self.trail_s, 0.0, 3600.0))
        s(self, "update_interval_s", check_number("web.update_interval_s", self.update_interval_s, 0.0, 60.0))
        s(self, "alerts_kept", check_number("web.alerts_kept", self.alerts_kept, 1, 100_000, integer=True))
        fov = self.sensor_fov_deg
        if (not isinstance(fov, list | tuple) or len(fov) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in fov)
                or not (0 < fov[0] <= 360 and 0 < fov[1] <= 180)):
            raise ConfigError("web.sensor_fov_deg", fov, "must be [horizontal, vertical] degrees in (0, 360] "
                              "and (0, 180] (360: a sensor that sees all round)")
        s(self, "sensor_fov_deg", (float(fov[0]), float(fov[1])))
        s(self, "sensor_max_range_m", check_number("web.sensor_max_range_m", self.sensor_max_range_m,
                                                   1.0, 1e6))
        s(self, "uav_telemetry_hz", check_number("web.uav_telemetry_hz", self.uav_telemetry_hz, 0.0, 50.0))
        if self.enabled:
            self._check_security()

    @staticmethod
    def _users(users: object) -> tuple[WebUser, ...]:
        if isinstance(users, str) or not isinstance(users, list | tuple):
            raise ConfigError("web.users", users, "must be a list of tables {name, password_hash}")
        out: list[WebUser] = []
        for i, u in enumerate(users):
            where = f"web.users[{i}]"
            if isinstance(u, WebUser):
                out.append(u)
                continue
            if not isinstance(u, Mapping) or set(u) != {"name", "password_hash"}:
                raise ConfigError(where, u, "must be a table { name = ..., password_hash = ... }")
            name = check_str(f"{where}.name", u["name"])
            if not _NAME_RE.fullmatch(name):
                raise ConfigError(f"{where}.name", name, "must be 1-64 characters of [A-Za-z0-9_.@-]")
            if any(o.name == name for o in out):
                raise ConfigError(f"{where}.name", name, "given twice")
            try:
                parse_hash(u["password_hash"])
            except ValueError as exc:
                raise ConfigError(f"{where}.password_hash", "(hidden)", str(exc)) from None
            out.append(WebUser(name, u["password_hash"]))
        return tuple(out)

    def _check_security(self) -> None:
        if self.tls_cert_file:
            _pem_file("web.tls_cert_file", self.tls_cert_file, "certificate")
            _pem_file("web.tls_key_file", self.tls_key_file, "private key")
        if is_loopback(self.bind):
            return
        if not self.tls_cert_file:
            raise ConfigError("web.bind", self.bind, "serving beyond the loopback needs TLS: set "
                              "web.tls_cert_file and web.tls_key_file")
        if not self.users:
            raise ConfigError("web.bind", self.bind, "serving beyond the loopback needs a login: set "
                              "web.users (python -m groundlink.web.auth NAME)")

    @property
    def tls(self) -> bool:
        return bool(self.tls_cert_file)

    @property
    def login_required(self) -> bool:
        return bool(self.users)

    def user_hash(self, name: str) -> str | None:
        return next((u.password_hash for u in self.users if u.name == name), None)


@dataclass(frozen=True)
class FoxgloveSection:
    """``[foxglove]``: the live picture for Foxglove (groundlink.adapters.foxglove_live), off by default:
    ``enabled``, ``bind`` (127.0.0.1; another address needs ``tls_cert_file`` and ``tls_key_file``: the
    Foxglove WebSocket protocol has no login of its own, so it is never served in the clear beyond the
    loopback), ``port`` (8765, Foxglove's default; 0: a free port, printed), ``update_interval_s``."""

    enabled: bool = False
    bind: str = "127.0.0.1"
    port: int = 8765
    tls_cert_file: str = ""
    tls_key_file: str = ""
    update_interval_s: float = 0.25

    def __post_init__(self) -> None:
        check_bool("foxglove.enabled", self.enabled)
        bind = check_str("foxglove.bind", self.bind)
        if bind != "localhost":
            try:
                ipaddress.ip_address(bind)
            except ValueError:
                raise ConfigError("foxglove.bind", bind, "must be an IP address (or localhost)") from None
        object.__setattr__(self, "port", check_number("foxglove.port", self.port, 0, 65535, integer=True))
        check_str("foxglove.tls_cert_file", self.tls_cert_file)
        check_str("foxglove.tls_key_file", self.tls_key_file)
        if bool(self.tls_cert_file) != bool(self.tls_key_file):
            raise ConfigError("foxglove.tls_key_file" if self.tls_cert_file else "foxglove.tls_cert_file", "",
                              "TLS needs both foxglove.tls_cert_file and foxglove.tls_key_file")
        object.__setattr__(self, "update_interval_s", check_number(
            "foxglove.update_interval_s", self.update_interval_s, 0.0, 60.0))
        if self.enabled:
            if self.tls_cert_file:
                _pem_file("foxglove.tls_cert_file", self.tls_cert_file, "certificate")
                _pem_file("foxglove.tls_key_file", self.tls_key_file, "private key")
            elif not is_loopback(bind):
                raise ConfigError("foxglove.bind", bind, "serving beyond the loopback needs TLS: set "
                                  "foxglove.tls_cert_file and foxglove.tls_key_file")
