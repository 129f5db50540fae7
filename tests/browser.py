"""A headless Chromium driven over the DevTools protocol (no extra Python package: websockets ships with viser).

Used by tests/test_edit.py and scripts/edit_screenshot.py. WebGL renders in
software with ``--use-angle=swiftshader --enable-unsafe-swiftshader``.
"""
from __future__ import annotations

import base64
import io
import itertools
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.request

import numpy as np


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Browser:
    """One headless Chromium page; ``close()`` ends the process group it started."""

    def __init__(self, width: int = 1000, height: int = 700):
        from websockets.sync.client import connect

        exe = chromium_path()
        if exe is None:
            raise RuntimeError("chromium is not installed")
        self.port = _free_port()
        self.profile = tempfile.mkdtemp(prefix="primo-chromium-")
        args = [exe, "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--ignore-gpu-blocklist", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                f"--remote-debugging-port={self.port}", f"--user-data-dir={self.profile}",
                f"--window-size={width},{height}", "about:blank"]
        if os.geteuid() == 0:
            args.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        self.ws = None
        self.size = (width, height)
        self._ids = itertools.count(1)
        self._connect = connect
        self._attach(timeout=30)

    def _attach(self, timeout: float) -> None:
        """Connect to the page target (again: a navigation may swap the page's renderer and detach us)."""
        if self.ws is not None:
            try:
                self.ws.close()
            except Exception:
                pass
        ws_url = None
        t_end = time.time() + timeout
        while time.time() < t_end and ws_url is None:
            try:
                pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=2).read())
                ws_url = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
            except (OSError, StopIteration, ValueError):
                time.sleep(0.2)
        if ws_url is None:
            self.close()
            raise RuntimeError("chromium did not open its DevTools port")
        self.ws = self._connect(ws_url, max_size=None, open_timeout=10)
        w, h = self.size
        self._call("Emulation.setDeviceMetricsOverride", width=w, height=h, deviceScaleFactor=1, mobile=False)

    def _call(self, method: str, **params):
        i = next(self._ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def call(self, method: str, **params):
        for attempt in range(5):
            try:
                return self._call(method, **params)
            except RuntimeError as exc:
                if "Not attached" not in str(exc) or attempt == 4:
                    raise
            except Exception:  # the socket went away with the old renderer
                if attempt == 4:
                    raise
            time.sleep(1.0)
            self._attach(timeout=10)

    def goto(self, url: str) -> None:
        self.call("Page.navigate", url=url)
        time.sleep(1.0)
        self._attach(timeout=10)  # after the navigation, on the page's current renderer

    def screenshot(self) -> np.ndarray:
        """The page as RGB (h, w, 3) uint8."""
        import imageio.v3 as iio

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return iio.imread(io.BytesIO(data))[..., :3]

    def screenshot_png(self, path) -> None:
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        with open(path, "wb") as fh:
            fh.write(data)

    def close(self) -> None:
        try:
            if getattr(self, "ws", None) is not None:
                self.ws.close()
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGTERM)  # the group this object started, by its id
                try:
                    self.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait()
            shutil.rmtree(self.profile, ignore_errors=True)


def wait_for(fn, timeout: float = 60.0, every: float = 0.5):
    """Call ``fn`` until it returns something true (returned) or ``timeout`` seconds pass (None)."""
    t = time.time() + timeout
    while time.time() < t:
        v = fn()
        if v is not None and v is not False:
            return v
        time.sleep(every)
    return None
