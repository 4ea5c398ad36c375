"""Headless Chromium driven over the DevTools protocol: for the replay's browser test and benchmark.

The system's browser (Debian's `chromium` package, or TRAJPRED_CHROMIUM), never a downloaded
build. One page, driven by a few protocol commands over the `websockets` package: evaluate a
JavaScript expression, move the mouse, take a screenshot. Linux only.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    """The browser to drive: TRAJPRED_CHROMIUM if set, else the first of CANDIDATES on PATH."""
    explicit = os.environ.get("TRAJPRED_CHROMIUM")
    if explicit:
        return explicit if shutil.which(explicit) else None
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


class BrowserError(RuntimeError):
    """The browser did not start, or a page command failed."""


class Chromium:
    """One headless browser with one page; a context manager that closes it."""

    def __init__(self, executable: str, width: int = 1600, height: int = 900):
        self.executable = executable
        self.width, self.height = width, height
        self.profile = Path(tempfile.mkdtemp(prefix="trajpred-chromium-"))
        self.process: subprocess.Popen | None = None
        self._ws = None
        self._stack = contextlib.ExitStack()
        self._next_id = 0
        self.errors: list[str] = []  # uncaught exceptions, console errors and failed loads in the page

    def open(self, url: str, timeout_s: float = 30.0) -> Chromium:
        """Starts the browser on url and attaches to its page."""
        command = [
            self.executable,
            "--headless=new",
            "--disable-gpu",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--disable-component-update",
            "--hide-scrollbars",
            "--mute-audio",
            f"--window-size={self.width},{self.height}",
            f"--user-data-dir={self.profile}",
            "--remote-debugging-port=0",  # it writes the port it chose into DevToolsActivePort
            url,
        ]
        if os.geteuid() == 0:
            command.insert(1, "--no-sandbox")  # Chromium refuses to run its sandbox as root
        self.process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while True:
            if self.process.poll() is not None:
                raise BrowserError(f"{self.executable} exited with {self.process.returncode} before it listened")
            if port_file.exists() and port_file.read_text().strip():
                break
            if time.monotonic() > deadline:
                raise BrowserError(f"{self.executable} did not open its DevTools port within {timeout_s} s")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        while True:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                break
            if time.monotonic() > deadline:
                raise BrowserError("the browser opened no page")
            time.sleep(0.1)
        self._ws = self._stack.enter_context(
            connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=timeout_s)
        )
        self.command("Runtime.enable")
        self.command("Log.enable")
        # Exactly width x height CSS px at scale 1, whatever the window's decorations take.
        self.command(
            "Emulation.setDeviceMetricsOverride",
            width=self.width,
            height=self.height,
            deviceScaleFactor=1,
            mobile=False,
        )
        self.command("Page.reload")  # from the top, so that nothing the page logged is missed
        return self

    def command(self, method: str, timeout_s: float = 30.0, **params) -> dict:
        """Sends one protocol command and returns its result (events in between are ignored)."""
        assert self._ws is not None, "open() first"
        self._next_id += 1
        self._ws.send(json.dumps({"id": self._next_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            message = json.loads(self._ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            self._note_error(message)
            if message.get("id") == self._next_id:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error']}")
                return message.get("result", {})

    def _note_error(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            self.errors.append(details.get("exception", {}).get("description") or details.get("text", "exception"))
        elif method == "Runtime.consoleAPICalled" and params.get("type") == "error":
            self.errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            self.errors.append(f"{entry.get('text')} {entry.get('url', '')}".strip())

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (JSON-serialisable values only)."""
        result = self.command("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise BrowserError(f"{expression!r}: {details.get('exception', {}).get('description') or details}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float = 30.0, poll_s: float = 0.2):
        """Polls until expression is truthy in the page; returns its value, raises BrowserError on
        timeout. An expression that throws counts as not yet (the page may still be loading)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                value = self.evaluate(expression)
            except BrowserError as exc:
                value = exc
            if value and not isinstance(value, BrowserError):
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"{expression!r} still {value!r} after {timeout_s} s")
            time.sleep(poll_s)

    def move_mouse(self, x: float, y: float) -> None:
        """A real pointer move to (x, y) CSS px from the page's top left."""
        self.command("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)

    def click(self, x: float, y: float) -> None:
        """A real left click at (x, y) CSS px: pressed, then released."""
        for kind in ("mousePressed", "mouseReleased"):
            self.command("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def screenshot(self, path: str | os.PathLike) -> Path:
        """The page as a PNG at path."""
        data = self.command("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        self._stack.close()
        self._ws = None
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        # Its helper processes may still write into the profile for a moment after it exits.
        for _ in range(10):
            shutil.rmtree(self.profile, ignore_errors=True)
            if not self.profile.exists():
                break
            time.sleep(0.2)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
