"""Headless Chromium for tests and benchmarks: load a page, dump its DOM, take a screenshot.

Each call starts a fresh browser with a throwaway profile and ends it before returning."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from evu_programs.errors import MissingDependencyError

__all__ = ["BROWSERS", "Chromium", "file_url"]

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def file_url(path: str | Path, fragment: str = "") -> str:
    """The file:// address of `path`, with `#fragment` when given."""
    return Path(path).resolve().as_uri() + (f"#{fragment}" if fragment else "")


class Chromium:
    """A headless Chromium found on PATH (Debian's `chromium` package)."""

    def __init__(self, binary: str | None = None, timeout: float = 120.0):
        found = binary or next((b for b in BROWSERS if shutil.which(b)), None)
        if not found or not shutil.which(found):
            raise MissingDependencyError("no chromium on PATH: install it with `apt-get install -y chromium`")
        self.binary, self.timeout = found, timeout
        self.last_wall_s = 0.0

    def _run(self, url: str, *args: str) -> str:
        with tempfile.TemporaryDirectory(prefix="evu-chromium-") as profile:
            command = [
                self.binary, "--headless", "--disable-gpu", "--no-first-run", "--disable-extensions",
                "--hide-scrollbars", "--mute-audio", f"--user-data-dir={profile}", *args, url,
            ]  # fmt: skip
            if os.geteuid() == 0:  # Chromium refuses to run as root inside its sandbox
                command.insert(1, "--no-sandbox")
            started = time.perf_counter()
            done = subprocess.run(command, capture_output=True, text=True, timeout=self.timeout, check=False)
            self.last_wall_s = time.perf_counter() - started
        if done.returncode != 0:
            raise RuntimeError(f"chromium exited {done.returncode}: {done.stderr.strip()[-500:]}")
        return done.stdout

    def dump_dom(self, url: str, *args: str) -> str:
        """The DOM after the page has loaded and its scripts ran, serialised as HTML; `args` are more
        Chromium switches (e.g. `--virtual-time-budget=1000` to let timers run before the dump)."""
        return self._run(url, *args, "--dump-dom")

    def screenshot(self, url: str, out: str | Path, size: tuple[int, int] = (1400, 1000)) -> Path:
        """A PNG of the page's first `size` pixels."""
        out = Path(out).resolve()
        out.parent.mkdir(parents=True, exist_ok=True)
        self._run(url, f"--screenshot={out}", f"--window-size={size[0]},{size[1]}")
        if not out.exists():
            raise RuntimeError(f"chromium wrote no screenshot to {out}")
        return out
