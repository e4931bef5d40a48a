"""report.html opened in a real browser: headless Chromium, driven over the DevTools protocol.

The page must load with no console error, no uncaught exception, no failed request and every
<img> decoded; a full-page screenshot is kept (its path is printed). `.ci/run` installs Debian's
`chromium` where it is missing; the test skips, saying so, only where no browser exists.

The DevTools protocol runs over a pipe (`--remote-debugging-pipe`: the browser reads commands on
fd 3 and writes replies on fd 4, NUL-separated JSON), so no network port and no extra package.
"""

from __future__ import annotations

import base64
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe", "--window-size=1280,2000")


def find_browser() -> str | None:
    return next((path for path in map(shutil.which, BROWSERS) if path), None)


class DevTools:
    """A headless Chromium with a fresh profile and a DevTools session on one page."""

    def __init__(self, executable: str, timeout: float = 60.0):
        self.timeout = timeout
        self.profile = tempfile.mkdtemp(prefix="demcal-chromium-")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # the browser's fd 3 reads our commands, its fd 4 carries its replies (bash places them there)
        self.proc = subprocess.Popen(
            ["bash", "-c", 'exec "$0" "$@" 3<&"$CDP_IN" 4>&"$CDP_OUT"', executable, *FLAGS,
             f"--user-data-dir={self.profile}", "about:blank"],
            pass_fds=(to_browser_r, from_browser_w), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            env={**os.environ, "CDP_IN": str(to_browser_r), "CDP_OUT": str(from_browser_w)})
        os.close(to_browser_r)
        os.close(from_browser_w)
        self.events: list[dict] = []
        self._replies: dict[int, dict] = {}
        self._cond = threading.Condition()
        self._next_id = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.session = None

    def _read(self) -> None:
        buffer = b""
        with os.fdopen(self._from_browser, "rb", buffering=0) as pipe:
            while chunk := pipe.read(65536):
                buffer += chunk
                *messages, buffer = buffer.split(b"\0")
                for raw in messages:
                    message = json.loads(raw)
                    with self._cond:
                        if "id" in message:
                            self._replies[message["id"]] = message
                        else:
                            self.events.append(message)
                        self._cond.notify_all()

    def send(self, method: str, params: dict | None = None, *, session: bool = True) -> dict:
        with self._cond:
            self._next_id += 1
            ident = self._next_id
        message = {"id": ident, "method": method, "params": params or {}}
        if session and self.session:
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        with self._cond:
            while ident not in self._replies:
                if not self._cond.wait(timeout=max(0.0, deadline - time.monotonic())):
                    raise TimeoutError(f"no reply to {method} within {self.timeout:.0f} s")
            reply = self._replies.pop(ident)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def wait_for(self, method: str) -> dict:
        deadline = time.monotonic() + self.timeout
        with self._cond:
            while True:
                for event in self.events:
                    if event.get("method") == method and event.get("sessionId") == self.session:
                        return event
                if not self._cond.wait(timeout=max(0.0, deadline - time.monotonic())):
                    raise TimeoutError(f"no {method} within {self.timeout:.0f} s")

    def open(self, url: str) -> None:
        target = self.send("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True},
                                 session=False)["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable")
        self.send("Page.navigate", {"url": url})
        self.wait_for("Page.loadEventFired")

    def close(self) -> None:
        try:
            self.send("Browser.close", session=False)
        except (TimeoutError, RuntimeError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_browser)
        shutil.rmtree(self.profile, ignore_errors=True)


def page_problems(tools: DevTools) -> list[str]:
    """Console errors, uncaught exceptions, failed requests and undecoded images of the open page."""
    problems = []
    for event in list(tools.events):
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            problems.append("exception: " + details.get("exception", {}).get("description", details.get("text", "")))
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            problems.append("console." + params["type"] + ": "
                            + " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            entry = params["entry"]
            problems.append(f"log: {entry.get('text')} {entry.get('url', '')}".strip())
        elif method == "Network.loadingFailed" and not params.get("canceled"):
            problems.append(f"request failed: {params.get('errorText')} ({params.get('type')})")
    broken = tools.send("Runtime.evaluate", {
        "expression": "JSON.stringify(Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0))"
                      ".map(i => i.getAttribute('src')))", "returnByValue": True})["result"]["value"]
    problems += [f"image not shown: {src}" for src in json.loads(broken)]
    return problems


def screenshot(tools: DevTools, path: Path) -> Path:
    data = tools.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True})["data"]
    path.write_bytes(base64.b64decode(data))
    return path


@pytest.fixture(scope="module")
def browser():
    executable = find_browser()
    if executable is None:
        pytest.skip("no Chromium here and none could be installed (.ci/run installs Debian's chromium as root)")
    return executable


def test_report_renders_in_headless_chromium(browser, planted_study, tmp_path):
    from demcal.report import build_report

    _, _, directory = planted_study
    path = build_report(directory)
    tools = DevTools(browser)
    try:
        tools.open(path.resolve().as_uri())
        problems = page_problems(tools)
        n_images = tools.send("Runtime.evaluate", {"expression": "document.images.length",
                                                   "returnByValue": True})["result"]["value"]
        title = tools.send("Runtime.evaluate", {"expression": "document.title", "returnByValue": True})["result"]["value"]
        shot = screenshot(tools, tmp_path / "report-screenshot.png")
    finally:
        tools.close()
    print(f"report screenshot kept at {shot}")
    assert problems == []
    assert n_images >= 4 and "report-test" in title
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    height = int.from_bytes(png[20:24], "big")
    assert height > 2000  # the whole page, not only the first screen


def test_the_browser_check_sees_a_broken_page(browser, tmp_path):
    """The same check on a page with a missing image and a script error must report both."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><title>broken</title></head><body>'
                    '<img src="figures/missing.png" alt="missing"><script>undefinedFunction();</script>'
                    '</body></html>')
    tools = DevTools(browser)
    try:
        tools.open(page.resolve().as_uri())
        time.sleep(0.2)  # let the error events arrive
        problems = page_problems(tools)
    finally:
        tools.close()
    assert any("undefinedFunction" in p for p in problems), problems
    assert any("missing.png" in p for p in problems), problems
