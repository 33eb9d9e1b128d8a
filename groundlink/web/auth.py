"""Logins of the operator view: scrypt password hashes and server-side sessions (adapter, stdlib only).

A password is kept in ``[web] users`` as ``scrypt$N$r$p$SALT$HASH`` (SALT and HASH base64, N a power of
two; :func:`hash_password`, or ``python -m groundlink.web.auth NAME`` which asks for the password and
prints the TOML line). Checking one costs a scrypt (~50 ms at N = 2**14): :func:`verify_password`
compares in constant time, and a failed login is answered only after a fixed delay by the server.

A successful login opens a session: 32 random bytes (``secrets.token_urlsafe``) handed to the browser
as an ``HttpOnly; SameSite=Strict`` cookie (``Secure`` under TLS), kept here with the user's name and its
expiry (``session_timeout_s`` of wall time after the last use). The name is what an acknowledgement is
attributed to.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SESSION_COOKIE", "Sessions", "hash_password", "parse_hash", "verify_password"]

SESSION_COOKIE = "gw_session"
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2**14, 8, 1
_MAXMEM = 64 * 2**20


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode("ascii")


def hash_password(password: str, *, salt: bytes | None = None, n: int = SCRYPT_N, r: int = SCRYPT_R,
                  p: int = SCRYPT_P) -> str:
    """``scrypt$N$r$p$SALT$HASH`` of ``password`` (a fresh 16-byte salt unless given)."""
    if not isinstance(password, str) or not password:
        raise ValueError("password: must be a non-empty string")
    salt = secrets.token_bytes(16) if salt is None else salt
    digest = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=_MAXMEM, dklen=32)
    return f"scrypt${n}${r}${p}${_b64(salt)}${_b64(digest)}"


def parse_hash(text: object) -> tuple[int, int, int, bytes, bytes]:
    """(n, r, p, salt, digest) of a hash string; ValueError naming what is wrong."""
    if not isinstance(text, str):
        raise ValueError("must be a string scrypt$N$r$p$SALT$HASH")
    parts = text.split("$")
    if len(parts) != 6 or parts[0] != "scrypt":
        raise ValueError("must read scrypt$N$r$p$SALT$HASH (python -m groundlink.web.auth NAME)")
    try:
        n, r, p = int(parts[1]), int(parts[2]), int(parts[3])
        salt, digest = base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)
    except ValueError:
        raise ValueError("N, r, p must be integers and SALT, HASH base64") from None
    if n < 2**10 or n & (n - 1) or not 1 <= r <= 64 or not 1 <= p <= 16 or 128 * n * r > _MAXMEM:
        raise ValueError(f"scrypt parameters N={n} r={r} p={p} out of bounds (N a power of two >= 1024)")
    if len(salt) < 8 or len(digest) < 16:
        raise ValueError("salt or hash too short")
    return n, r, p, salt, digest


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches the stored hash (constant-time comparison)."""
    n, r, p, salt, digest = parse_hash(stored)
    got = hashlib.scrypt(password.encode("utf-8", "surrogatepass"), salt=salt, n=n, r=r, p=p,
                         maxmem=_MAXMEM, dklen=len(digest))
    return hmac.compare_digest(got, digest)


@dataclass
class _Session:
    user: str
    expires_s: float


class Sessions:
    """Open sessions (thread-safe): ``open(user) -> token``, ``user_of(token) -> name | None``."""

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic,
                 max_sessions: int = 1000):
        self.timeout_s = float(timeout_s)
        self.clock = clock
        self.max_sessions = max_sessions
        self._lock = threading.Lock()
        self._by_token: dict[str, _Session] = {}

    def open(self, user: str) -> str:
        token = secrets.token_urlsafe(32)
        now = self.clock()
        with self._lock:
            self._expire(now)
            if len(self._by_token) >= self.max_sessions:  # the oldest go first
                oldest = sorted(self._by_token.items(), key=lambda kv: kv[1].expires_s)
                for tok, _ in oldest[: len(self._by_token) - self.max_sessions + 1]:
                    del self._by_token[tok]
            self._by_token[token] = _Session(user, now + self.timeout_s)
        return token

    def user_of(self, token: str | None) -> str | None:
        """The session's user (and its expiry pushed on), or None for an unknown or expired token."""
        if not token:
            return None
        now = self.clock()
        with self._lock:
            s = self._by_token.get(token)
            if s is None or s.expires_s < now:
                self._by_token.pop(token, None)
                return None
            s.expires_s = now + self.timeout_s
            return s.user

    def close(self, token: str | None) -> None:
        with self._lock:
            self._by_token.pop(token or "", None)

    def _expire(self, now: float) -> None:
        for tok in [t for t, s in self._by_token.items() if s.expires_s < now]:
            del self._by_token[tok]


def main(argv: list[str] | None = None) -> int:
    """``python -m groundlink.web.auth NAME``: ask for a password twice, print the ``[web] users`` entry."""
    import argparse
    import getpass
    import sys

    ap = argparse.ArgumentParser(prog="python -m groundlink.web.auth",
                                 description="a [web] users entry (scrypt password hash)")
    ap.add_argument("name", help="the operator's login name (acknowledgements are attributed to it)")
    args = ap.parse_args(argv)
    pw = getpass.getpass("password: ")
    if pw != getpass.getpass("again: "):
        print("the passwords differ", file=sys.stderr)
        return 2
    try:
        h = hash_password(pw)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f'users = [{{ name = "{args.name}", password_hash = "{h}" }}]')
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
