"""The operator view's test rig (test support, not a test module): a real ground link process with
``[web]`` on, fed by a test publisher on Zenoh, a headless Chromium (Debian's ``chromium`` and
``chromium-driver``) driven by Selenium, an emulated UAV for the telemetry, the alert console's
listener for the acknowledgements.

Readiness is a line (the ground link's ``READY ... web=URL``), a Zenoh subscriber seen by the publisher
(``wait_for_subscribers``) or a JavaScript condition polled by Selenium's wait; never a sleep. Every
process is stopped by PID: the ground link by its ProcGroup, chromedriver and the browsers under it by
:meth:`Browser.close` (``driver.quit()``, then SIGKILL to any of the PIDs noted at start that is left).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from bench.browser import CHROMEDRIVER, CHROMIUM, Browser, have_browser  # noqa: F401 -- the tests' rig
from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from tests.integration.procs import VENV_BIN

SWARM = "web"
ORIGIN = (51.35, -2.0, 120.0)


def self_signed(dir_: Path) -> tuple[Path, Path]:
    """A certificate for 127.0.0.1 and its key (openssl), for the TLS ground link."""
    cert, key = dir_ / "web.pem", dir_ / "web.key"
    subprocess.run([shutil.which("openssl") or "openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key), "-out", str(cert), "-days",
                    "2", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    key.chmod(0o600)
    return cert, key


def groundlink_toml(db: Path, zenoh_port: int, console_port: int, *, uav_url: str | None = None,
                    net: Path | None = None, web: str = "") -> str:
    uavs = f'[{{ sysid = 1, url = "{uav_url}" }}]' if uav_url else "[]"
    road = f'[map]\nfile = "{net}"\noffset_enu_m = [0.0, 0.0]\n' if net else ""
    return f"""
[swarm]
name = "{SWARM}"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{zenoh_port}"]
multicast_scouting = false
gossip_scouting = false
[mavlink]
gcs_urls = ["udpout:127.0.0.1:{console_port}"]
uavs = {uavs}
[tracks]
timeout_s = 5.0
[record]
path = "{db}"
[process]
status_interval_s = 1.0
{road}
[web]
enabled = true
port = 0
update_interval_s = 0.1
{web}
"""


def groundlink_cmd(config: Path) -> list[str]:
    return [str(VENV_BIN / "groundwatch-groundlink"), "run", "--config", str(config)]


class Publisher:
    """Fused track batches onto the ground link's Zenoh (connects to its listen endpoint)."""

    def __init__(self, zenoh_port: int):
        self.bus = Bus(ZenohSettings(mode="peer", connect=(f"tcp/127.0.0.1:{zenoh_port}",),
                                     multicast_scouting=False, gossip_scouting=False)).open()

    def ready(self, uav: int = 1, timeout_s: float = 15.0) -> bool:
        return self.bus.wait_for_subscribers(keys.tracks_key(SWARM, uav, "fused"), timeout_s)

    def publish(self, batch: wire.TrackBatch) -> None:
        self.bus.publish(keys.tracks_key(SWARM, batch.uav_id, "fused"), wire.encode(batch))

    def close(self) -> None:
        self.bus.close()


def grid_batch(uav: int, t_s: float, ids: list[int], xy: np.ndarray, v_mps: np.ndarray) -> wire.TrackBatch:
    """A fused batch of tracks at ENU ``xy`` (n, 2) with velocities (n, 2)."""
    n = len(ids)
    state = np.zeros((n, 6))
    state[:, 0], state[:, 3] = xy[:, 0], xy[:, 1]
    state[:, 1], state[:, 4] = v_mps[:, 0], v_mps[:, 1]
    P = np.broadcast_to(np.diag([1.0, 0.1, 0.5, 1.0, 0.1, 0.5]), (n, 6, 6)).copy()
    return wire.TrackBatch(uav_id=uav, kind="fused", t_s=t_s, track_id=np.array(ids, dtype=np.uint64),
                           state=state, covariance=P, contributors=np.full(n, 1, dtype=np.uint64))
