"""The operator's page in a real headless browser (issue 15): Debian's chromium, driven by
Selenium through Debian's chromium-driver, both found on PATH (``.ci/run`` installs them; the
tests skip with the reason elsewhere). Everything listens on 127.0.0.1, on ports picked free
(the page's port is 0: the service says which it got), and every process and the browser are
stopped at teardown, even on failure.

* live: 8 aircraft under ``groundstation run --web``, two of them forced head-on; the page
  draws all 8, the pair's alert escalates and then clears on the page, the page's table
  agrees with ``/api/state``, and a screenshot is saved (``GS_SCREENSHOT=path`` keeps it);
* replay: ``groundstation replay tests/data/mavproxy_fleet.tlog --web``: the slider scrubs
  through the recorded flight, play advances it and pause stops it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from groundstation.shell import course as course_mod
from groundstation.avoid import geo

from .conftest import REPO, free_udp_port

sys.path.insert(0, str(REPO / "tests"))
from test_replay_mavproxy import stop  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
try:
    import selenium  # noqa: F401
    HAVE_SELENIUM = True
except ImportError:
    HAVE_SELENIUM = False

pytestmark = [
    pytest.mark.e2e, pytest.mark.browser,
    pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="no headless browser: install Debian's chromium and "
                       "chromium-driver (apt-get install chromium chromium-driver; .ci/run does)"),
    pytest.mark.skipif(not HAVE_SELENIUM, reason="selenium is not installed (the test extra has it)"),
]

LOG = REPO / "tests" / "data" / "mavproxy_fleet.tlog"
HEAD_ON = (7, 8)        # sysids of the forced pair (plane IDs 6 and 7)


def head_on_course(path: Path) -> Path:
    """Six aircraft on parallel north-south legs 300 m apart, far from each other, and two more
    500 m apart flying head-on along one east-west line south of them."""
    frame = geo.LocalFrame(32.6, -85.49)

    def ll(x, y):
        lat, lon = frame.to_geo(np.array([float(x)]), np.array([float(y)]))
        return float(lat[0]), float(lon[0]), 400.0

    routes = {}
    for k in range(6):
        x = -750.0 + 300.0 * k
        routes[k] = course_mod.Route(k, ll(x, 0.0), np.array([ll(x, 1500.0), ll(x, 3000.0)]))
    routes[6] = course_mod.Route(6, ll(-250.0, -600.0), np.array([ll(1500.0, -600.0), ll(3000.0, -600.0)]))
    routes[7] = course_mod.Route(7, ll(250.0, -600.0), np.array([ll(-1500.0, -600.0), ll(-3000.0, -600.0)]))
    course_mod.save(course_mod.Course(routes, name="head_on_8"), path)
    return path


class Proc:
    def __init__(self, args, workdir: Path, name: str):
        self.out_path, self.err_path = workdir / f"{name}.out", workdir / f"{name}.err"
        self._out, self._err = open(self.out_path, "w"), open(self.err_path, "w")
        self.proc = subprocess.Popen([sys.executable, *map(str, args)], cwd=REPO, stdout=self._out, stderr=self._err)

    def stop(self):
        stop(self.proc, timeout=15.0)
        self._out.close()
        self._err.close()

    def wait_for(self, pattern: str, path: Path, timeout: float = 30.0) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = re.search(pattern, path.read_text())
            if m:
                return m
            assert self.proc.poll() is None, f"exited {self.proc.returncode}:\n{self.err_path.read_text()[-3000:]}"
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} in {timeout:.0f} s:\n{path.read_text()[-3000:]}")


@pytest.fixture
def procs(tmp_path):
    started = []

    def start(args, name):
        p = Proc(args, tmp_path, name)
        started.append(p)
        return p
    try:
        yield start
    finally:
        for p in reversed(started):
            p.stop()


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as DriverService
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1500,900"):
        opts.add_argument(a)
    driver = webdriver.Chrome(service=DriverService(executable_path=DRIVER), options=opts)
    try:
        yield driver
    finally:
        driver.quit()


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def until(fn, timeout: float, what: str, step: float = 0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = fn()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.mark.xdist_group("busy")
def test_live_page_draws_8_aircraft_and_a_head_on_alert_that_escalates_and_clears(tmp_path, procs, browser):
    course = head_on_course(tmp_path / "head_on.course")
    port = free_udp_port()
    speed, origin = 4.0, time.monotonic()
    decisions = tmp_path / "decisions.jsonl"
    svc = procs(["-m", "groundstation.tools.cli", "run", "--json", "--connect", f"udpin:127.0.0.1:{port}", "--web", "127.0.0.1:0",
                 "--decisions", decisions, "--duration", 90, "--sim-clock", f"{speed}@{origin}"], "gs")
    url = svc.wait_for(r"operator's page on (http://127\.0\.0\.1:\d+/)", svc.err_path).group(1)
    svc.wait_for(r" open\n", svc.err_path)
    procs(["-m", "simlink.fleet_cli", course, "--gcs", f"udpout:127.0.0.1:{port}", "--bind", "127.0.0.1",
           "--duration", 95, "--clock-origin", origin, "--speed", speed, "--quiet"], "fleet")
    browser.get(url)
    until(lambda: browser.execute_script("return window.gs.drawn") == 8, 20, "8 aircraft drawn")
    assert sorted(browser.execute_script("return window.gs.sysids")) == list(range(1, 9))
    # each aircraft's label names its phase of flight: the fleet flies its missions, en route
    until(lambda: (lbs := browser.execute_script("return window.gs.labels")) and len(lbs) == 8
          and all(lb.endswith(" en-route") for lb in lbs), 20, "every label naming its phase")

    # the head-on pair: its alert rises to a warning (or the resolution), then clears, on the page
    key = "-".join(map(str, HEAD_ON))

    def seen():
        return browser.execute_script(f"return window.gs.alertsSeen['{key}'] || []")

    until(lambda: {"warning", "resolution"} & set(seen()), 40, f"the {key} alert to escalate")
    try:        # the picture is best with the service resolving it, if it comes to that
        until(lambda: "resolution" in seen(), 8, "the resolution")
    except AssertionError:
        pass
    browser.save_screenshot(str(tmp_path / "operator.png"))
    if os.environ.get("GS_SCREENSHOT"):
        shutil.copy(tmp_path / "operator.png", os.environ["GS_SCREENSHOT"])
    # while the alert shows, the page's side panel lists it at its level
    # (read in one script: the panel redraws on every state, so an element found by one call
    # can be gone by the next)
    level = browser.execute_script(
        f"const li = document.querySelector(\"#alerts li[data-pair='{key}']\"); return li ? li.dataset.level : null")
    assert level in (None, "advisory", "warning", "resolution"), level
    until(lambda: seen()[-1:] == ["none"], 60, f"the {key} alert to clear")
    levels = seen()
    assert levels[0] == "advisory", levels                         # it started as an advisory
    rank = {"advisory": 1, "warning": 2, "resolution": 3, "none": 0}
    peak = max(range(len(levels)), key=lambda k: rank[levels[k]])
    assert rank[levels[peak]] >= 2 and levels[-1] == "none"
    # up to its peak it only rose, and after it only fell: it never flickered
    assert all(rank[a] < rank[b] for a, b in zip(levels[:peak], levels[1:peak + 1])), levels
    assert all(rank[a] > rank[b] for a, b in zip(levels[peak:], levels[peak + 1:])), levels

    # the page's numbers are /api/state's: compare one snapshot (the page may be one behind)
    def same_snapshot():
        api = get_json(url + "api/state")
        page_time = browser.execute_script("return window.gs.state && window.gs.state.time")
        if page_time != api["time"]:
            return None
        rows = browser.execute_script("""return [...document.querySelectorAll('#aircraft tbody tr')].map(r =>
            ({sysid: +r.dataset.sysid, mode: r.querySelector('.mode').textContent, alt: r.querySelector('.alt').textContent,
              speed: r.querySelector('.speed').textContent, heading: r.querySelector('.heading').textContent}))""")
        return api, rows
    api, rows = until(same_snapshot, 10, "the page and /api/state on one snapshot", step=0.02)
    assert len(rows) == len(api["aircraft"]) == 8
    by = {a["sysid"]: a for a in api["aircraft"]}
    for r in rows:
        a = by[r["sysid"]]
        assert (r["mode"], r["alt"], r["speed"], r["heading"]) == (a["mode"], f"{a['alt']:.1f}", f"{a['speed']:.1f}",
                                                                    f"{a['heading']:.0f}"), (r, a)
        for field in ("sysid", "link", "lat", "lon", "alt", "heading", "speed", "mode", "held", "target",
                      "rtt_s", "loss", "telemetry_hz"):
            assert field in a
    for al in api["alerts"]:
        assert set(al) >= {"pair", "level", "range_m", "t_cpa_s", "miss_m"}

    # the decision log: the file, the API and the page's list are the same records
    logged = until(lambda: decisions.read_text().splitlines(), 5, "a decision in the log")
    recs = [json.loads(x) for x in logged]
    ours = [r for r in recs if r["aircraft"] in HEAD_ON and r["kind"] == "intervention"]
    assert ours and all(set(HEAD_ON) - {r["aircraft"]} <= set(r["intruders"]) for r in ours), ours
    api_d = get_json(url + "api/decisions")["decisions"]
    assert api_d[:len(recs)] == recs[:len(api_d)]
    later = get_json(url + f"api/decisions?since={recs[0]['t']}")["decisions"]
    assert all(r["t"] > recs[0]["t"] for r in later)
    with pytest.raises(urllib.error.HTTPError) as bad:
        get_json(url + "api/decisions?since=yesterday")
    assert bad.value.code == 400
    assert browser.find_elements("css selector", "#decisions li")


def test_replay_page_scrubs_through_the_mavproxy_log(tmp_path, procs, browser):
    rp = procs(["-m", "groundstation.tools.cli", "replay", LOG, "--web", "127.0.0.1:0"], "replay")
    url = rp.wait_for(r"open (http://127\.0\.0\.1:\d+/)", rp.out_path).group(1)
    data = get_json(url + "api/replay")
    n = len(data["frames"])
    assert n > 20 and data["duration_s"] > 20
    browser.get(url)
    until(lambda: browser.execute_script("return window.gs.replay && window.gs.replay.frames"), 10, "the replay")
    drawn = {}
    for i in (0, n // 3, n // 2, n - 1):
        browser.execute_script(f"const s = document.getElementById('slider'); s.value = {i}; "
                               "s.dispatchEvent(new Event('input'))")
        st = browser.execute_script("return [window.gs.replay.index, window.gs.state.t_s, window.gs.drawn, "
                                    "window.gs.state.aircraft.map(a => [a.sysid, a.x, a.y])]")
        assert st[0] == i and st[1] == data["frames"][i]["t_s"]
        assert st[2] == len(data["frames"][i]["aircraft"])
        assert st[2] == 4 or i == 0                 # all four fly, once the log has heard them all
        assert st[3] == [[a["sysid"], a["x"], a["y"]] for a in data["frames"][i]["aircraft"]]
        assert browser.find_element("id", "rtime").text.startswith(f"{data['frames'][i]['t_s']:.1f} s")
        drawn[i] = st[3]
    assert drawn[0] != drawn[n // 2]               # the aircraft moved between the frames
    # play advances, pause stops
    browser.execute_script("const s = document.getElementById('slider'); s.value = 0; s.dispatchEvent(new Event('input'))")
    browser.find_element("id", "play").click()
    until(lambda: browser.execute_script("return window.gs.replay.index") >= 3, 10, "play to advance")
    browser.find_element("id", "play").click()
    stopped = browser.execute_script("return window.gs.replay.index")
    time.sleep(0.6)
    assert browser.execute_script("return window.gs.replay.index") == stopped
    assert not browser.execute_script("return window.gs.replay.playing")
