"""A headless Chromium driven by Selenium (Debian's ``chromium`` and ``chromium-driver``): the operator
view's browser tests and ``bench.latency``'s alert -> page figure read the page's state through it.

Launch flags for a machine without a display or a GPU, a fresh profile each time; no download (the
system browser and its own driver, matched by Debian). :meth:`Browser.close` quits the driver, then
kills by PID any of chromedriver's descendants noted at start or found then that is left.
"""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path

from sitl.demo_procs import pid_running

__all__ = ["CHROMEDRIVER", "CHROMIUM", "CHROMIUM_FLAGS", "Browser", "have_browser"]

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1500,900")


def _children(pid: int) -> list[int]:
    """Every descendant PID of ``pid`` (from /proc), deepest last."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        for k in map(int, kids):
            out.append(k)
            todo.append(k)
    return out


class Browser:
    """Headless Chromium under chromedriver (Selenium), a fresh profile in ``profile_dir``."""

    def __init__(self, profile_dir: Path, accept_insecure_certs: bool = False):
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        opts = webdriver.ChromeOptions()
        opts.binary_location = CHROMIUM
        for flag in CHROMIUM_FLAGS:
            opts.add_argument(flag)
        opts.add_argument(f"--user-data-dir={profile_dir}")
        opts.accept_insecure_certs = accept_insecure_certs
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        self.service = Service(CHROMEDRIVER)
        self.driver = webdriver.Chrome(service=self.service, options=opts)
        self.pids = [self.service.process.pid, *_children(self.service.process.pid)]

    def js(self, script: str, *args):
        return self.driver.execute_script(script, *args)

    def wait_js(self, condition: str, timeout_s: float = 10.0, what: str = ""):
        """Poll ``return (condition)`` until it is truthy; its value. AssertionError with the browser's
        console on time-out."""
        from selenium.common.exceptions import TimeoutException
        from selenium.webdriver.support.ui import WebDriverWait

        try:
            return WebDriverWait(self.driver, timeout_s, poll_frequency=0.02).until(
                lambda d: d.execute_script(f"return ({condition});"))
        except TimeoutException:
            raise AssertionError(f"not within {timeout_s} s: {what or condition}\nbrowser console:\n"
                                 + "\n".join(str(e) for e in self.console())) from None

    def console(self) -> list:
        with contextlib.suppress(Exception):
            return self.driver.get_log("browser")
        return []

    def close(self) -> None:
        pids = self.pids + [p for p in _children(self.pids[0]) if p not in self.pids]
        with contextlib.suppress(Exception):
            self.driver.quit()
        for pid in reversed(pids):
            if pid_running(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def have_browser() -> str | None:
    """Why the browser tests cannot run here (None: they can)."""
    for exe in (CHROMIUM, CHROMEDRIVER):
        if not Path(exe).exists():
            return f"{exe} is missing: `make test` installs Debian's chromium and chromium-driver"
    return None
