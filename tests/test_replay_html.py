"""The HTML replay viewer in a real headless browser (Chromium, driven over the DevTools protocol).

The browser is started with `--remote-debugging-pipe` and spoken to over its
pipes, so nothing beyond Chromium itself is needed (no driver, no Python
package). Skipped, with the reason, where no Chromium is installed
(Debian: `apt-get install chromium`); CHROMIUM=/path/to/binary picks one.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import select
import shutil
import signal
import tempfile
import time

import numpy as np
import pytest
from test_replay import GraphAgent

from magnet.agents import make
from magnet.harness.play import play_games
from magnet.harness.tournament import tournament_games
from magnet.pommerman.render import render_rgb
from magnet.replay import load
from magnet.replay.html import save_html
from magnet.replay.record import Recorder

CHROMIUM = os.environ.get("CHROMIUM") or next(
    filter(None, map(shutil.which, ("chromium", "chromium-browser", "google-chrome", "chrome"))), None
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium on this machine (apt-get install chromium, or set CHROMIUM=...)"
)
CELL = 40


def _above_4(fd: int) -> int:
    """The same pipe end on a descriptor number above 4 (the original is closed)."""
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return moved


class Browser:
    """One headless Chromium page over the DevTools protocol's pipe transport (JSON messages ending in NUL)."""

    def __init__(self, binary: str) -> None:
        to_r, self.to_w = os.pipe()
        self.from_r, from_w = os.pipe()
        to_r, from_w = (_above_4(fd) for fd in (to_r, from_w))  # so dup2 to 3 and 4 cannot overwrite them
        self.profile = tempfile.mkdtemp(prefix="replay_chromium_")
        args = [binary, "--headless=new", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu",
                "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--mute-audio",
                f"--user-data-dir={self.profile}", "--force-device-scale-factor=1", "about:blank"]  # fmt: skip
        # The protocol's pipes are fds 3 (commands in) and 4 (replies out) of the browser.
        devnull = os.open(os.devnull, os.O_WRONLY)
        actions = [(os.POSIX_SPAWN_DUP2, to_r, 3), (os.POSIX_SPAWN_DUP2, from_w, 4),
                   (os.POSIX_SPAWN_DUP2, devnull, 1), (os.POSIX_SPAWN_DUP2, devnull, 2)]  # fmt: skip
        self.pid = os.posix_spawn(binary, args, os.environ, file_actions=actions)
        os.close(devnull)
        os.close(to_r)
        os.close(from_w)
        self.buf, self.next_id, self.events, self.session = b"", 0, [], None
        target = self.send("Target.createTarget", {"url": "about:blank"})
        self.session = self.send("Target.attachToTarget", {"targetId": target["targetId"], "flatten": True})[
            "sessionId"
        ]
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.send(f"{domain}.enable")
        self.send("Emulation.setDeviceMetricsOverride", {"width": 1100, "height": 760, "deviceScaleFactor": 1,
                                                         "mobile": False})  # fmt: skip

    def _message(self, deadline: float) -> dict:
        while b"\0" not in self.buf:
            ready, _, _ = select.select([self.from_r], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError("the browser did not answer")
            chunk = os.read(self.from_r, 1 << 20)
            if not chunk:
                raise RuntimeError("the browser closed its pipe")
            self.buf += chunk
        text, _, self.buf = self.buf.partition(b"\0")
        return json.loads(text)

    def send(self, method: str, params: dict | None = None, timeout: float = 60) -> dict:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if self.session:
            msg["sessionId"] = self.session
        os.write(self.to_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._message(deadline)
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_for(self, method: str, timeout: float = 60) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            for i, event in enumerate(self.events):
                if event.get("method") == method:
                    return self.events.pop(i)
            self.events.append(self._message(deadline))

    def js(self, expression: str):
        result = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def rect(self, element: str) -> list[float]:
        return self.js(f"(() => {{ const r = document.getElementById('{element}').getBoundingClientRect();"
                       " return [r.x, r.y, r.width, r.height]; })()")  # fmt: skip

    def click(self, element: str, fraction: float = 0.5) -> None:
        """A real mouse click (press and release) at `fraction` of the element's width, mid-height."""
        x, y, w, h = self.rect(element)
        for kind in ("mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", {"type": kind, "x": x + w * fraction, "y": y + h / 2,
                                                   "button": "left", "clickCount": 1})  # fmt: skip

    def key(self, key: str, code: str, keycode: int) -> None:
        for kind in ("keyDown", "keyUp"):
            self.send("Input.dispatchKeyEvent", {"type": kind, "key": key, "code": code,
                                                 "windowsVirtualKeyCode": keycode})  # fmt: skip

    def screenshot(self, element: str) -> np.ndarray:
        from PIL import Image

        x, y, w, h = self.rect(element)
        shot = self.send("Page.captureScreenshot", {"format": "png", "clip": {"x": x, "y": y, "width": w,
                                                                             "height": h, "scale": 1}})  # fmt: skip
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(shot["data"]))).convert("RGB"))

    def close(self) -> None:
        try:
            self.session = None
            self.send("Browser.close", timeout=10)
        except (RuntimeError, TimeoutError, OSError):
            pass
        deadline = time.monotonic() + 15
        while os.waitpid(self.pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > deadline:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
                break
            time.sleep(0.05)
        os.close(self.to_w)
        os.close(self.from_r)
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """A recorded game with relevance graphs, written as a page and opened in the browser."""
    folder = tmp_path_factory.mktemp("html")
    recorder = Recorder(folder, Recorder.first(1))
    play_games(GraphAgent(), make("heuristic"), tournament_games(7, 1), 1, team_names=("graphs", "heuristic"),
               recorder=recorder)  # fmt: skip
    replay = load(recorder.written[0])
    assert replay.steps >= 12 and replay.graphs is not None
    path = save_html(replay, folder / "game.html", cell_px=CELL)
    browser = Browser(CHROMIUM)
    try:
        browser.send("Page.navigate", {"url": path.resolve().as_uri()})
        browser.wait_for("Page.loadEventFired")
        deadline = time.monotonic() + 30
        while browser.js("document.body.dataset.ready") != "1":
            assert time.monotonic() < deadline, "the page never finished drawing"
            time.sleep(0.05)
        yield browser, replay
    finally:
        browser.close()


def _step(browser: Browser) -> int:
    text = browser.js("document.getElementById('step').textContent")
    k, total = (int(v) for v in text.removeprefix("step ").split(" / "))
    assert int(browser.js("document.body.dataset.step")) == k
    return k


def _errors(browser: Browser) -> list[dict]:
    """Uncaught exceptions, console.error calls and error log entries seen so far."""
    out = []
    for e in browser.events:
        method, params = e.get("method"), e.get("params", {})
        if (
            method == "Runtime.exceptionThrown"
            or (method == "Runtime.consoleAPICalled" and params.get("type") == "error")
            or (method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error")
        ):
            out.append(e)
    return out


def test_page_loads_offline_without_console_errors(page):
    browser, replay = page
    assert _step(browser) == 0
    assert browser.js("document.getElementById('step').textContent") == f"step 0 / {replay.steps}"
    assert _errors(browser) == []
    urls = {e["params"]["request"]["url"].split(":")[0] for e in browser.events if e.get("method") ==
            "Network.requestWillBeSent"}  # fmt: skip
    assert urls <= {"file", "data"}
    # The watch for errors does see one.
    browser.js("setTimeout(() => { throw new Error('probe'); }, 0); 0")
    browser.js("new Promise((resolve) => setTimeout(resolve, 50))")
    time.sleep(0.2)
    browser.js("0")
    assert any("probe" in json.dumps(e) for e in _errors(browser))
    browser.events.clear()


def test_controls_change_the_step(page):
    browser, replay = page
    T = replay.steps
    browser.click("first")
    for _ in range(3):
        browser.click("next")
    assert _step(browser) == 3
    browser.click("prev")
    assert _step(browser) == 2
    browser.key("ArrowRight", "ArrowRight", 39)
    assert _step(browser) == 3
    browser.click("last")
    assert _step(browser) == T
    browser.click("next")  # stays at the end
    assert _step(browser) == T
    browser.click("first")
    assert _step(browser) == 0
    browser.click("scrub", 0.5)
    k = _step(browser)
    assert 0 < k < T and int(browser.js("document.getElementById('scrub').value")) == k
    browser.click("play")
    time.sleep(1.0)
    browser.click("play")  # pause
    moved = _step(browser)
    assert moved > k
    time.sleep(0.4)
    assert _step(browser) == moved  # paused
    # The side table shows the agents of the displayed state.
    cells = browser.js("[...document.querySelectorAll('#stats tbody tr')].map(tr => [...tr.cells].map(c => "
                       "c.textContent))")  # fmt: skip
    agents = replay.states[moved].agents
    for i, row in enumerate(cells):
        assert row[2] == replay.agents[i]
        assert (int(row[3]), int(row[4]), row[5]) == (agents[i, 3], agents[i, 4], "yes" if agents[i, 5] else "no")


def test_a_screenshot_of_a_step_is_the_engines_picture_of_its_board(page):
    browser, replay = page
    browser.js("document.getElementById('graph-agent').value = '-1';")
    if browser.js("document.getElementById('timers').checked"):
        browser.click("timers")
    browser.click("first")
    k = 11
    for _ in range(k):
        browser.key("ArrowRight", "ArrowRight", 39)
    assert _step(browser) == k
    shot = browser.screenshot("board")
    want = render_rgb(replay.states[k].board, CELL)
    assert shot.shape == want.shape
    assert (shot != want).any(axis=2).sum() == 0
    assert not np.array_equal(want, render_rgb(replay.states[0].board, CELL))  # the step matters

    # The selected agent's relevance graph is drawn over the board, its strongest edge named.
    seat = replay.graphs[k][0]["rows"][0]
    browser.js(f"const s = document.getElementById('graph-agent'); s.value = '{seat}'; s.onchange();")
    drawn = browser.screenshot("board")
    assert (drawn != want).any(axis=2).sum() > 200
    graph = replay.graphs[k][0]
    w = graph["weights"][0].copy()
    w[graph["types"] < 0] = -np.inf
    for j, agent in enumerate(graph["columns"]):  # no edge to itself or to a dead agent
        if agent == seat or not replay.states[k].agents[agent, 2]:
            w[j] = -np.inf
    info = browser.js("document.getElementById('graph-info').textContent")
    head = f"agent {seat}, strongest edges: "
    assert info.startswith(head)
    strongest = float(info.removeprefix(head).split("; ")[0].split()[-1])
    assert strongest == pytest.approx(float(np.max(w)), rel=5e-3)
