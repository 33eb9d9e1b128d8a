"""A swarm certificate authority and per-process certificates for Zenoh mutual TLS (the ``openssl`` CLI).

One CA per swarm signs one certificate per process; the certificate's common name is who the
process is to Zenoh's access control (payload.adapters.zenoh_acl): ``uav<N>`` for the payload of
UAV N, ``groundlink`` for the ground link. Keys are EC P-256 (PKCS#8 PEM), written 0600.

Operators::

    python -m payload.adapters.zenoh_certs --out DIR --uavs 3

writes ``DIR/ca.pem`` (the CA certificate: goes to every machine), ``DIR/ca.key`` (the CA's key: keep
it off the swarm), and ``DIR/<name>.pem`` + ``DIR/<name>.key`` for ``uav1 .. uav3`` and ``groundlink``
(each pair goes to its own machine only). Tests call :func:`make_swarm` in a temporary directory.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

_NAME_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")
DEFAULT_DAYS = 825
CA_DAYS = 3650


class CertError(RuntimeError):
    """openssl is missing or refused to make a key or certificate (its stderr in the message)."""


@dataclass(frozen=True)
class Identity:
    """One process's files: its certificate and private key (PEM), and the swarm CA's certificate."""

    name: str
    cert_file: Path
    key_file: Path
    ca_file: Path


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not on PATH")
    done = subprocess.run([exe, *args], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise CertError(f"openssl {args[0]} failed ({done.returncode}): {done.stderr.strip()[-500:]}")


def _check_name(name: object) -> str:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"name={name!r}: must be 1-32 chars of [a-z0-9_-] starting with a letter")
    return name


def make_ca(out: str | Path, *, name: str = "groundwatch-ca", days: int = CA_DAYS) -> tuple[Path, Path]:
    """A self-signed CA in ``out``: ``(ca.pem, ca.key)``. ``name`` is its common name."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cert, key = out / "ca.pem", out / "ca.key"
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", str(key), "-out", str(cert), "-days", str(days), "-subj", f"/CN={name}",
        "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )
    os.chmod(key, 0o600)
    return cert, key


def make_identity(out: str | Path, name: str, ca_cert: str | Path, ca_key: str | Path, *,
                  days: int = DEFAULT_DAYS) -> Identity:
    """``out/<name>.pem`` and ``out/<name>.key`` signed by the CA, common name ``name``, usable as TLS
    server and client (subjectAltName ``DNS:<name>``, ``DNS:localhost``, ``IP:127.0.0.1``)."""
    name = _check_name(name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cert, key, csr, ext = (out / f"{name}{s}" for s in (".pem", ".key", ".csr", ".ext"))
    ext.write_text(
        f"subjectAltName=DNS:{name},DNS:localhost,IP:127.0.0.1\nbasicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n",
        encoding="utf-8",
    )
    try:
        _openssl(
            "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}",
        )
        os.chmod(key, 0o600)
        _openssl(
            "x509", "-req", "-in", str(csr), "-CA", str(ca_cert), "-CAkey", str(ca_key), "-CAcreateserial",
            "-out", str(cert), "-days", str(days), "-extfile", str(ext),
        )
    finally:
        csr.unlink(missing_ok=True)
        ext.unlink(missing_ok=True)
    return Identity(name, cert, key, Path(ca_cert))


def uav_name(uav_id: int) -> str:
    """The certificate common name of UAV ``uav_id``'s payload: ``uav<N>``."""
    return f"uav{uav_id}"


GROUNDLINK_NAME = "groundlink"


def make_swarm(out: str | Path, uavs: int, *, extra: tuple[str, ...] = ()) -> dict[str, Identity]:
    """A CA and identities ``uav1 .. uav<uavs>``, ``groundlink`` and ``extra`` names in ``out``."""
    if isinstance(uavs, bool) or not isinstance(uavs, int) or not 0 <= uavs <= 64:
        raise ValueError(f"uavs={uavs!r}: must be an integer in [0, 64]")
    ca_cert, ca_key = make_ca(out)
    names = [uav_name(i) for i in range(1, uavs + 1)] + [GROUNDLINK_NAME, *extra]
    return {n: make_identity(out, n, ca_cert, ca_key) for n in names}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m payload.adapters.zenoh_certs", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--out", required=True, help="directory to write ca.pem, ca.key, <name>.pem, <name>.key")
    ap.add_argument("--uavs", type=int, required=True, help="number of UAVs (certificates uav1 .. uavN)")
    ap.add_argument("--extra", action="append", default=[], help="a further process name (repeatable)")
    args = ap.parse_args(argv)
    try:
        made = make_swarm(args.out, args.uavs, extra=tuple(args.extra))
    except (ValueError, CertError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for ident in made.values():
        print(f"{ident.name}: {ident.cert_file} {ident.key_file}")
    print(f"ca: {Path(args.out) / 'ca.pem'} (ca.key: keep it off the swarm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
