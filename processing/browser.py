"""Headless Chromium driven over the Chrome DevTools protocol on a pipe (``--remote-debugging-pipe``:
JSON messages, NUL-terminated, commands on fd 3, replies and events on fd 4), standard library
only. Used by ``arcpro view --screenshot`` and the tests: open a page, wait for a promise the page
exposes (an event, never a sleep), take a PNG screenshot.

The browser runs without GPU and network features: WebGL through ANGLE on SwiftShader (software),
a fresh profile folder, no first-run, sync, component updates or QUIC.
"""
from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--disable-extensions", "--mute-audio", "--hide-scrollbars",
         "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")


class BrowserError(RuntimeError):
    """The browser is missing, died, or the page failed (the message carries its console output)."""


def find_chromium(path: str | None = None) -> str:
    for name in ([path] if path else []) + ["chromium", "chromium-browser", "google-chrome"]:
        exe = shutil.which(name) if os.sep not in name else (name if os.access(name, os.X_OK) else None)
        if exe:
            return exe
    raise BrowserError("no Chromium found (Debian: apt-get install chromium; scripts/setup.sh installs it)"
                       if not path else f"browser {path} not found or not executable")


@dataclass
class PageResult:
    value: object  # what the page's promise resolved to (JSON)
    png: bytes
    console: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)  # every URL the page asked for


class _Spawned:
    """The browser process (started by ``os.posix_spawn``): poll, and stop with SIGTERM, then
    SIGKILL when it has not exited within 30 s."""

    def __init__(self, pid: int):
        self.pid, self.returncode = pid, None

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def stop(self) -> None:
        if self.poll() is not None:
            return
        fd = os.pidfd_open(self.pid)  # readable when the process exits (Linux >= 5.3)
        try:
            os.kill(self.pid, signal.SIGTERM)
            select.select([fd], [], [], 30.0)
        finally:
            os.close(fd)
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)


class _Pipe:
    def __init__(self, proc: _Spawned, write_fd: int, read_fd: int, deadline: float, log_path: str):
        self.proc, self.wfd, self.rfd, self.deadline, self.log_path = proc, write_fd, read_fd, deadline, log_path
        self.buf, self.next_id, self.events, self.console, self.requests = b"", 0, [], [], []

    def _read_message(self) -> dict:
        while b"\0" not in self.buf:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise BrowserError("the page did not finish in time" + self._tail())
            ready, _, _ = select.select([self.rfd], [], [], min(left, 5.0))
            if not ready:
                if self.proc.poll() is not None:
                    raise BrowserError(f"chromium exited with {self.proc.returncode}" + self._tail())
                continue
            chunk = os.read(self.rfd, 1 << 20)
            if not chunk:
                raise BrowserError(f"chromium closed the DevTools pipe (exit {self.proc.poll()})" + self._tail())
            self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        msg = json.loads(raw)
        if msg.get("method") == "Network.requestWillBeSent":
            self.requests.append(msg["params"]["request"]["url"])
        elif msg.get("method") == "Runtime.consoleAPICalled":
            args = msg["params"].get("args", [])
            self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in args))
        elif msg.get("method") == "Runtime.exceptionThrown":
            d = msg["params"]["exceptionDetails"]
            self.console.append("exception: " + str(d.get("exception", {}).get("description", d.get("text"))))
        return msg

    def _tail(self) -> str:
        out = ("; page console: " + " | ".join(self.console[-15:])) if self.console else ""
        if self.proc.poll() is not None:  # the browser's own last words (its log is mostly D-Bus noise)
            try:
                with open(self.log_path, "rb") as f:
                    lines = [l for l in f.read().decode("utf-8", "replace").splitlines() if "dbus" not in l]
                out += "; chromium: " + " | ".join(lines[-8:])
            except OSError:
                pass
        return out

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        data = json.dumps(msg).encode() + b"\0"
        try:
            while data:
                data = data[os.write(self.wfd, data):]
        except BrokenPipeError:
            raise BrowserError(f"chromium is gone (exit {self.proc.poll()})" + self._tail()) from None
        while True:
            reply = self._read_message()
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error'].get('message')}" + self._tail())
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def wait_event(self, method: str, session: str) -> dict:
        for i, ev in enumerate(self.events):
            if ev["method"] == method and ev.get("sessionId") == session:
                return self.events.pop(i)
        while True:
            msg = self._read_message()
            if msg.get("method") == method and msg.get("sessionId") == session:
                return msg


def render_page(url: str, ready_expression: str, *, width: int = 1280, height: int = 800,
                timeout_s: float = 300.0, browser: str | None = None) -> PageResult:
    """Open ``url`` in headless Chromium, wait until the promise ``ready_expression`` resolves
    (evaluated after the page's load event), then screenshot the viewport. Raises
    :class:`BrowserError` with the page's console output when something fails."""
    exe = find_chromium(browser)
    work = tempfile.mkdtemp(prefix="arcpro-chromium-")
    to_browser_r, to_browser_w = os.pipe()
    from_browser_r, from_browser_w = os.pipe()
    # the browser reads commands on fd 3 and writes replies on fd 4: posix_spawn dup2s the pipe ends
    # there in the child (from copies at fds >= 10, so that neither end sits on 3 or 4 already);
    # every other descriptor of ours is close-on-exec
    cmd_r, cmd_w = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD_CLOEXEC, 10), fcntl.fcntl(from_browser_w, fcntl.F_DUPFD_CLOEXEC, 10)
    for fd in (to_browser_r, from_browser_w):
        os.close(fd)
    to_browser_r, from_browser_w = cmd_r, cmd_w
    argv = [exe, *FLAGS, f"--user-data-dir={os.path.join(work, 'profile')}", "--remote-debugging-pipe",
            f"--window-size={width},{height}", "about:blank"]
    log_path = os.path.join(work, "chromium.log")
    proc = _Spawned(os.posix_spawn(exe, argv, os.environ, file_actions=[
        (os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
        (os.POSIX_SPAWN_OPEN, 1, log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600),
        (os.POSIX_SPAWN_DUP2, 1, 2), (os.POSIX_SPAWN_DUP2, cmd_r, 3), (os.POSIX_SPAWN_DUP2, cmd_w, 4)]))
    os.close(to_browser_r)
    os.close(from_browser_w)
    pipe = _Pipe(proc, to_browser_w, from_browser_r, time.monotonic() + timeout_s, log_path)
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for method in ("Page.enable", "Runtime.enable", "Network.enable"):
            pipe.call(method, session=session)
        pipe.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}, session)
        pipe.call("Page.navigate", {"url": url}, session)
        while True:  # the first load event may still be the blank tab's
            pipe.wait_event("Page.loadEventFired", session)
            href = pipe.call("Runtime.evaluate", {"expression": "location.href", "returnByValue": True}, session)
            if href.get("result", {}).get("value") != "about:blank":
                break
        res = pipe.call("Runtime.evaluate", {"expression": ready_expression, "awaitPromise": True,
                                             "returnByValue": True}, session)
        if "exceptionDetails" in res:
            d = res["exceptionDetails"]
            raise BrowserError(f"the page failed: {d.get('exception', {}).get('description', d.get('text'))}"
                               + pipe._tail())
        value = res.get("result", {}).get("value")
        shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session)
        result = PageResult(value, base64.b64decode(shot["data"]), list(pipe.console), list(pipe.requests))
        try:
            pipe.call("Browser.close")
        except BrowserError:
            pass
        return result
    finally:
        os.close(to_browser_w)
        os.close(from_browser_r)
        proc.stop()
        shutil.rmtree(work, ignore_errors=True)
