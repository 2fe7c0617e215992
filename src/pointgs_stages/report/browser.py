"""Headless Chromium over the DevTools protocol, with the standard library alone: open a page from disk, run
JavaScript in it, read back the errors it logged, take screenshots.

The viewer's browser test (``tests/test_viewer.py``) and ``bench/viewer.py`` drive the viewer page
(:mod:`pointgs_stages.report.viewer`) with it; by hand::

    python -m pointgs_stages.report.browser results/demo/viewer/index.html --layer gt --screenshot gt.png

Why the DevTools protocol and not ``chromium --headless --screenshot``: the page draws with WebGL inside
requestAnimationFrame callbacks, which ``--virtual-time-budget`` (the only way to make the one-shot screenshot wait)
starves, and it clocks virtual time, so no load time could be measured through it. The protocol is JSON over a
websocket; the small client below (RFC 6455 text frames, client-masked) is all that the lock would otherwise need a
package for.

WebGL: headless Chromium has no GPU here and draws WebGL with SwiftShader on the CPU, which it no longer falls back
to without ``--enable-unsafe-swiftshader``.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

#: Executables tried in order by :func:`find_chromium` (Debian's package installs ``chromium``).
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserError(RuntimeError):
    """Chromium could not be started, or did not answer in time."""


def find_chromium() -> str | None:
    """The Chromium executable: ``$POINTGS_CHROMIUM`` when set, else the first of :data:`CHROMIUM_NAMES` on PATH."""
    explicit = os.environ.get("POINTGS_CHROMIUM")
    if explicit:
        return explicit if shutil.which(explicit) else None
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


class _WebSocket:
    """A blocking websocket client for one ``ws://host:port/path`` (text messages only, as the protocol sends)."""

    def __init__(self, url: str, timeout: float):
        if not url.startswith("ws://"):
            raise BrowserError(f"not a ws:// address: {url}")
        host_port, _, path = url[len("ws://") :].partition("/")
        host, _, port = host_port.partition(":")
        self.sock = socket.create_connection((host, int(port or 80)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET /{path} HTTP/1.1\r\nHost: {host_port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise BrowserError("the DevTools websocket closed during its handshake")
            head += chunk
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status + b" ":
            raise BrowserError(f"DevTools websocket handshake refused: {status.decode(errors='replace')}")
        self.buffer = head.split(b"\r\n\r\n", 1)[1]

    def _read(self, size: int) -> bytes:
        while len(self.buffer) < size:
            chunk = self.sock.recv(max(65536, size - len(self.buffer)))
            if not chunk:
                raise BrowserError("the DevTools websocket closed")
            self.buffer += chunk
        data, self.buffer = self.buffer[:size], self.buffer[size:]
        return data

    def send(self, text: str) -> None:
        payload = text.encode()
        header = bytearray([0x81])  # FIN, text frame
        if len(payload) < 126:
            header.append(0x80 | len(payload))
        elif len(payload) < 1 << 16:
            header += bytes([0x80 | 126]) + struct.pack(">H", len(payload))
        else:
            header += bytes([0x80 | 127]) + struct.pack(">Q", len(payload))
        mask = os.urandom(4)  # a client masks every frame it sends (RFC 6455, 5.3)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(bytes(header) + mask + masked)

    def receive(self) -> str:
        message = b""
        while True:
            first, second = self._read(2)
            opcode, length = first & 0x0F, second & 0x7F
            if length == 126:
                length = struct.unpack(">H", self._read(2))[0]
            elif length == 127:
                length = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if second & 0x80 else None
            payload = self._read(length)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if opcode == 0x8:
                raise BrowserError("the DevTools websocket was closed by Chromium")
            if opcode == 0x9:  # ping: answer, keep reading
                self.sock.sendall(bytes([0x8A, 0x80 | len(payload)]) + b"\0\0\0\0" + payload)
                continue
            if opcode in (0x0, 0x1, 0x2):
                message += payload
                if first & 0x80:
                    return message.decode()

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class Browser:
    """One headless Chromium with one page, driven over the DevTools protocol; a context manager.

    Every JavaScript error of the page (uncaught exceptions, ``console.error``, the browser's own error log entries)
    is kept in :attr:`errors` as text, in order.

    Args:
        executable: the Chromium to run; None = :func:`find_chromium`.
        width: the window's width in CSS pixels.
        height: the window's height in CSS pixels.
        timeout: seconds that one protocol call, and Chromium's start, may take.
    """

    def __init__(self, executable: str | None = None, width: int = 1280, height: int = 800, timeout: float = 60.0):
        self.executable = executable or find_chromium()
        if not self.executable:
            raise BrowserError(f"no Chromium found (tried $POINTGS_CHROMIUM and {', '.join(CHROMIUM_NAMES)})")
        self.width, self.height, self.timeout = width, height, timeout
        self.errors: list[str] = []
        self.events: list[dict] = []
        self._next_id = 0
        self._profile = Path(tempfile.mkdtemp(prefix="pointgs-chromium-"))
        self._stderr = open(self._profile.parent / f"{self._profile.name}.log", "w+")
        flags = [
            "--headless", "--remote-debugging-port=0", f"--user-data-dir={self._profile}",
            f"--window-size={width},{height}", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-background-networking",
            "--hide-scrollbars", "--mute-audio",
        ]  # fmt: skip
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            flags.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox
        self.process = subprocess.Popen([self.executable, *flags, "about:blank"], stdout=subprocess.DEVNULL,
                                        stderr=self._stderr)  # fmt: skip
        try:
            self.ws = _WebSocket(self._page_address(), timeout)
            for domain in ("Runtime", "Page", "Log"):
                self.call(f"{domain}.enable")
            # the viewport itself (--window-size counts the window's frame)
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                      mobile=False)  # fmt: skip
        except BaseException:
            self.close()
            raise

    def _page_address(self) -> str:
        """The page target's websocket address, once Chromium has written its DevToolsActivePort file."""
        port_file = self._profile / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                self._stderr.seek(0)
                raise BrowserError(
                    f"{self.executable} exited ({self.process.returncode}): {self._stderr.read()[-2000:]}"
                )
            if port_file.is_file() and port_file.read_text().strip():
                port = port_file.read_text().split()[0]
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=self.timeout) as answer:
                    targets = json.load(answer)
                pages = [t for t in targets if t.get("type") == "page"]
                if pages:
                    return pages[0]["webSocketDebuggerUrl"]
            time.sleep(0.05)
        raise BrowserError(f"{self.executable} did not open its DevTools port in {self.timeout:.0f} s")

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _event(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        self.events.append(message)
        if method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            text = details.get("exception", {}).get("description") or details.get("text", "exception")
            self.errors.append(f"uncaught: {text}")
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            args = [str(a.get("value", a.get("description", ""))) for a in params.get("args", [])]
            self.errors.append("console.error: " + " ".join(args))
        elif method == "Log.entryAdded":
            entry = params.get("entry", {})
            if entry.get("level") == "error":
                self.errors.append(f"log ({entry.get('source')}): {entry.get('text')} {entry.get('url', '')}".strip())

    def call(self, method: str, **params: Any) -> dict:
        """Sends one protocol command and returns its ``result``; events that arrive meanwhile are recorded."""
        self._next_id += 1
        call_id = self._next_id
        self.ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.receive())
            if message.get("id") == call_id:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error'].get('message')}")
                return message.get("result", {})
            if "method" in message:
                self._event(message)

    def open(self, path_or_url: str | os.PathLike) -> None:
        """Navigates to a file (as a ``file://`` address; a fragment after ``#`` is kept) or URL and waits for its
        load event."""
        address = str(path_or_url)
        if "://" not in address:
            file_part, hash_mark, fragment = address.partition("#")
            address = Path(file_part).resolve().as_uri() + hash_mark + fragment
        seen = len(self.events)
        self.call("Page.navigate", url=address)
        self.wait_event("Page.loadEventFired", since=seen)

    def wait_event(self, method: str, since: int = 0) -> dict:
        """The first event ``method`` recorded after index ``since``, waiting for it up to the timeout."""
        deadline = time.monotonic() + self.timeout
        while True:
            for message in self.events[since:]:
                if message.get("method") == method:
                    return message
            if time.monotonic() > deadline:
                raise BrowserError(f"no {method} in {self.timeout:.0f} s")
            time.sleep(0.02)
            self.call("Runtime.evaluate", expression="0")  # a round trip: lets pending events arrive

    def evaluate(self, expression: str, await_promise: bool = False) -> Any:
        """The value of a JavaScript expression in the page (JSON-serialisable values only)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise BrowserError(f"{expression[:80]}: {details.get('exception', {}).get('description', details)}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float | None = None, every_s: float = 0.05) -> Any:
        """Polls ``expression`` until it is truthy; its value. Raises BrowserError after ``timeout`` seconds."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"{expression!r} still false after {timeout or self.timeout:.0f} s; "
                                   f"page errors: {self.errors}")  # fmt: skip
            time.sleep(every_s)

    def screenshot(self, path: str | os.PathLike) -> Path:
        """Writes a PNG of the page's viewport to ``path``."""
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """Ends Chromium (by its own pid) and removes its temporary profile."""
        ws = getattr(self, "ws", None)
        if ws is not None:
            try:
                ws.send(json.dumps({"id": self._next_id + 1, "method": "Browser.close", "params": {}}))
            except OSError:
                pass
            ws.close()
            self.ws = None
        if self.process.poll() is None:
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.terminate()
                try:
                    self.process.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
        self._stderr.close()
        Path(self._stderr.name).unlink(missing_ok=True)
        shutil.rmtree(self._profile, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.report.browser PAGE [--layer ID] [--scene NAME] --screenshot OUT.png``."""
    parser = argparse.ArgumentParser(prog="python -m pointgs_stages.report.browser", description=main.__doc__)
    parser.add_argument("page", help="a viewer page (results/<ds>/viewer/index.html)")
    parser.add_argument("--screenshot", required=True, type=Path)
    parser.add_argument("--layer", default=None, help="rgb, pointgs, segments, baseline, gt or correct")
    parser.add_argument("--scene", default=None, help="the scene to show (default: the first)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=800)
    args = parser.parse_args(argv)
    fragment = "&".join(f"{k}={v}" for k, v in (("scene", args.scene), ("layer", args.layer)) if v)
    try:
        with Browser(width=args.width, height=args.height) as browser:
            browser.open(args.page + (f"#{fragment}" if fragment else ""))
            browser.wait_for("window.viewer && window.viewer.drawn > 0", timeout=120)
            browser.screenshot(args.screenshot)
            errors = browser.errors
    except BrowserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for error in errors:
        print(f"page error: {error}", file=sys.stderr)
    print(args.screenshot)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
