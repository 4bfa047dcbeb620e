"""`dhn monitor --web`: the dashboard in a real headless Chromium (Debian's chromium, driven by Playwright).

* live: a real 8-building swarm (own router, credentials on; the dashboard with the monitor role's
  credentials), paced at 120x real time so a dispatch step lasts 0.5 wall seconds; the page's simulated time,
  agents alive, CHP power and mean air equal `dhn monitor --once --json` taken at the same moment (the same
  simulated step: both decode the same readings message, so the values must be identical); a SIGKILLed agent
  process is marked on the map; extra browsers attach and detach;
* replay: a finished `dhn simulate` run folder; the page shows its last quarter's values, the slider moves;
* binding: 127.0.0.1 unless a host is given; every route refuses writes; bad input exits 2 with one line.

Chromium missing: the test fails under CI (.ci/run installs it and sets CI), and is skipped elsewhere.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import numpy as np
import pytest

from dhn.bus.session import wait_listening
from tests.bus.test_access import _find_monitor_config
from tests.paths import REPO

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_web")]

CHROMIUM = "/usr/bin/chromium"


def _chromium() -> str:
    path = shutil.which("chromium") or (CHROMIUM if os.path.exists(CHROMIUM) else None)
    if path is None:
        msg = "Debian's chromium is not installed (apt-get install -y chromium; .ci/run does)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 60.0, proc: subprocess.Popen | None = None) -> None:
    alive = None if proc is None else (lambda: proc.poll() is None)
    if not wait_listening(f"tcp/127.0.0.1:{port}", timeout_s, alive=alive):
        exited = proc is not None and proc.poll() is not None
        raise AssertionError(f"the dashboard exited with code {proc.returncode}" if exited
                             else f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


def _get(url: str, method: str = "GET") -> tuple[int, bytes]:
    req = urllib.request.Request(url, method=method, data=b"{}" if method in ("POST", "PUT") else None)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _stop(*procs: subprocess.Popen, grace_s: float = 20.0) -> None:
    for p in procs:
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        if p is None:
            continue
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _web(*args: str) -> tuple[subprocess.Popen, int, str]:
    port = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "dhn", "monitor", *args, "--web", f"127.0.0.1:{port}"], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _wait_port(port, 60.0, p)
    return p, port, f"http://127.0.0.1:{port}"


def _listen_addresses(port: int) -> set[str]:
    """Local addresses of the TCP sockets listening on `port` (from /proc/net/tcp and tcp6)."""
    out = set()
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, p = f[1].rsplit(":", 1)
            if f[3] == "0A" and int(p, 16) == port:       # 0A: LISTEN
                if name == "tcp":
                    out.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
                else:
                    out.add(addr)
    return out


@pytest.fixture
def browser():
    exe = _chromium()
    from playwright.sync_api import sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


def _open(browser, url: str, errors: list[str]):
    page = browser.new_page(viewport={"width": 1300, "height": 1100})
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return page


def _page_values(page) -> dict:
    """What the page shows (text) and the raw value behind it (data-value) for the compared fields."""
    return page.evaluate("""() => {
        const g = (id) => { const e = document.getElementById(id); return [e.textContent, e.dataset.value]; };
        return {sim_time: g("sim-time"), agents_alive: g("agents-alive"), chp_kw: g("chp-kw"),
                mean_air_c: g("mean-air"), setpoint_kw: g("setpoint-kw"), priority: g("priority")};
    }""")


# ---------------------------------------------------------------------------------------------- live
@pytest.mark.slow
def test_live_dashboard_matches_monitor_once_and_marks_a_killed_agent(browser, tmp_path):
    prefix = f"web{uuid.uuid4().hex[:10]}"
    ep = f"tcp/127.0.0.1:{_free_port()}"
    swarm = subprocess.Popen([sys.executable, "-m", "dhn", "-v", "swarm", "--listen", ep, "--prefix", prefix,
                              "--quiet", "--timeout", "900", "--buildings", "8", "--days", "1", "--controller",
                              "random", "--no-mpc", "--realtime", "120", "--keep-logs", "--out",
                              str(tmp_path / "swarm")], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
    lines: list[str] = []
    web = workdir = None
    errors: list[str] = []
    try:
        mon_cfg = _find_monitor_config(swarm, lines, timeout_s=120)
        workdir = mon_cfg.parent.parent                 # the run's private folder (its logs: --keep-logs)
        mon = ["--connect", ep, "--prefix", prefix, "--zenoh-config", str(mon_cfg)]
        web, port, url = _web(*mon)
        page = _open(browser, url, errors)
        page.wait_for_function("window.dhn && window.dhn.ready && window.dhn.mapReady && "
                               "document.getElementById('agents-alive').textContent === '8'", timeout=180_000)
        assert page.locator("#buildings").inner_text() == "8"
        assert page.locator("#map circle.bld").count() == 8
        assert page.locator("#controller").inner_text() in ("random", "market (random or fqi)")

        # the page against `dhn monitor --once --json` at the same moment, i.e. the same simulated step: the page
        # refreshes 4 times a second and a step lasts 0.5 s (120x real time), so it shows every step; it records
        # what its header showed for each one (window.dhn.shown). --once prints a snapshot (after its interpreter
        # and session start, a few seconds); what the page showed for that snapshot's simulated time must be the
        # same values: both decoded the same readings message, so the floats are identical, and the text is
        # that value rounded as the page formats it
        same, attempts = 0, []
        # an idle machine's --once tends to land on a quarter-hour's last step, which the page's 4 Hz ticks miss
        # more often; a shifted start moves the next snapshot off that phase
        while same < 3 and len(attempts) < 40:
            r = subprocess.run([sys.executable, "-m", "dhn", "monitor", *mon, "--once", "--json", "--timeout", "30"],
                               cwd=REPO, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
            once = json.loads(r.stdout)
            shown = page.evaluate("(t) => window.dhn.shown[t] || null", once["sim_time"])
            attempts.append((once["sim_time"], shown))
            if shown is None:
                time.sleep(0.2 + 0.15 * (len(attempts) % 4))     # a tick skipped that step: another snapshot
                continue
            same += 1
            assert shown["sim_time"][0] == once["sim_time"]
            assert shown["agents_alive"][0] == str(once["agents_alive"]) == "8"
            assert float(shown["chp_kw"][1]) == once["chp_kw"] and shown["chp_kw"][0] == f"{once['chp_kw']:.1f}"
            assert float(shown["mean_air_c"][1]) == once["mean_air_c"]
            assert shown["mean_air_c"][0] == f"{once['mean_air_c']:.2f}"
        assert same >= 3, attempts
        # GET /api/snapshot is the same object as --once --json (its keys; values of the dashboard's own moment)
        status, body = _get(url + "/api/snapshot")
        snap = json.loads(body)
        assert status == 200 and list(snap)[:6] == list(once)[:6] == ["sim_time", "agents_alive", "chp_kw",
                                                                       "setpoint_kw", "mean_air_c", "priority"]
        assert set(snap) == set(once)

        # more browsers attach and detach; the first keeps updating
        extra = [_open(browser, url, errors) for _ in range(3)]
        for p in extra:
            p.wait_for_function("window.dhn && window.dhn.ready", timeout=60_000)
        assert json.loads(_get(url + "/api/info")[1])["clients"] == 4
        for p in extra:
            p.close()
        deadline = time.monotonic() + 30
        while json.loads(_get(url + "/api/info")[1])["clients"] != 1 and time.monotonic() < deadline:
            time.sleep(0.5)
        assert json.loads(_get(url + "/api/info")[1])["clients"] == 1
        frames = page.evaluate("window.dhn.frames")
        page.wait_for_function(f"window.dhn.frames > {frames}", timeout=30_000)

        # SIGKILL the agent process of building 3: the map marks it (no agent, then the plant's watchdog)
        hosted = {int(i): int(pid) for pid, i in re.findall(r"agent (\d+): hosting building\(s\) \[(\d+)\]",
                                                              (workdir / "agents.log").read_text())}
        assert sorted(hosted) == list(range(8)), hosted
        os.kill(hosted[3], signal.SIGKILL)
        page.wait_for_function("document.querySelector('#map circle.bld[data-i=\"3\"]').classList.contains('noagent')"
                               " && document.getElementById('agents-alive').textContent === '7'", timeout=60_000)
        page.wait_for_function("document.querySelector('#map circle.bld[data-i=\"3\"]').classList.contains("
                               "'watchdog')", timeout=60_000)
        marked = page.eval_on_selector_all("#map circle.bld.noagent", "els => els.map(e => e.dataset.i)")
        assert marked == ["3"]
        assert page.locator("#map path.mark.noagent").count() == 1
        events = page.locator("#events").inner_text()
        # the joins of the 8 agents: one event, or a few when their tokens arrive apart (a loaded machine)
        from dhn.bus.security import parse_ids
        joins = re.findall(r"joined \((\d+)\): ([\d, -]+)", events)
        joined = [i for _n, ids in joins for i in parse_ids(ids)]
        assert "left (1): 3" in events and sorted(joined) == list(range(8)), events
        assert all(int(n) == len(parse_ids(ids)) for n, ids in joins), joins
        assert "on the substation watchdog (no live agent): 3" in events, events
        shot = tmp_path / "dashboard-live.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 20_000
        assert errors == []
        # nothing on the page's server writes: every route refuses POST, PUT and DELETE
        for route in ("/", "/api/info", "/api/snapshot", "/api/layout", "/api/stream", "/static/dashboard.js"):
            for method in ("POST", "PUT", "DELETE"):
                assert _get(url + route, method)[0] == 405, (route, method)
    finally:
        _stop(web, swarm)
        if workdir is not None:
            shutil.rmtree(workdir, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- replay
@pytest.mark.slow
def test_replay_of_a_run_folder_shows_its_last_step(browser, tmp_path):
    import datetime as dt

    from dhn.engine.simulate import RunConfig, simulate
    out = tmp_path / "run"
    simulate(RunConfig(controller="random", objective="arbitrage", days=1, start=dt.date(2014, 1, 1), out=out,
                       buildings=8, progress=False, mpc=False, band_c=(19.0, 21.0)))
    z = np.load(out / "timeseries.npz")
    web, port, url = _web("--run", str(out))
    errors: list[str] = []
    try:
        assert _listen_addresses(port) == {"127.0.0.1"}
        page = _open(browser, url, errors)
        page.wait_for_function("window.dhn && window.dhn.ready && window.dhn.mapReady", timeout=60_000)
        v = _page_values(page)
        assert v["sim_time"][0] == "2014-01-01T23:45:00"                     # the last quarter (its start)
        for key, arr, nd in (("chp_kw", "random__chp_kw", 1), ("mean_air_c", "random__mean_air_c", 2),
                             ("setpoint_kw", "random__setpoint_kw", 1), ("priority", "random__priority", 3)):
            want = float(z[arr][-1])
            assert math.isfinite(want)
            assert float(v[key][1]) == want and v[key][0] == f"{want:.{nd}f}", (key, v[key], want)
        # the run's own band (summary.json band_c), not the default one, on the air plot and the legend
        assert json.loads(_get(url + "/api/info")[1])["comfort_c"] == [19.0, 21.0]
        assert page.locator("#band-lo").inner_text() == "19" and page.locator("#band-hi").inner_text() == "21"
        snap = json.loads(_get(url + "/api/snapshot")[1])
        assert snap["sim_time"] == "2014-01-01T23:45:00" and snap["chp_kw"] == float(z["random__chp_kw"][-1])
        # the map's dots are coloured by the last quarter's air temperatures, one per building
        assert page.locator("#map circle.bld").count() == 8
        fills = page.eval_on_selector_all("#map circle.bld", "els => els.map(e => e.getAttribute('fill'))")
        assert len(set(fills)) > 1 and "#adb5bd" not in fills
        # the slider back to the first quarter
        page.locator("#slider").fill("0")
        page.locator("#slider").dispatch_event("input")
        v0 = _page_values(page)
        assert v0["sim_time"][0] == "2014-01-01T00:00:00"
        assert float(v0["chp_kw"][1]) == float(z["random__chp_kw"][0])
        page.screenshot(path=str(tmp_path / "dashboard-replay.png"), full_page=True)
        assert (tmp_path / "dashboard-replay.png").stat().st_size > 20_000
        assert errors == []
        assert _get(url + "/api/run", "POST")[0] == 405
    finally:
        _stop(web)


# ---------------------------------------------------------------------------------------------- binding, input
def test_web_address_defaults_to_loopback():
    from dhn.monitor.web.model import WebAddressError, parse_web_address
    assert parse_web_address(None) == ("127.0.0.1", 8050)
    assert parse_web_address("8050") == ("127.0.0.1", 8050)
    assert parse_web_address("9001") == ("127.0.0.1", 9001)
    assert parse_web_address("0.0.0.0:8050") == ("0.0.0.0", 8050)
    assert parse_web_address("[::1]:8050") == ("::1", 8050)
    for bad in ("abc", ":8050", "host:99999", "1.2.3.4:x"):
        with pytest.raises(WebAddressError):
            parse_web_address(bad)


@pytest.mark.slow
def test_web_binds_what_it_is_told_and_rejects_bad_input(tmp_path):
    import datetime as dt

    from dhn.engine.simulate import RunConfig, simulate
    out = tmp_path / "run"
    simulate(RunConfig(controller="default", objective="arbitrage", days=1, start=dt.date(2014, 1, 1), out=out,
                       buildings=4, progress=False, mpc=False))
    port = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "dhn", "monitor", "--web", str(port), "--run", str(out)], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_port(port, 60.0, p)
        assert _listen_addresses(port) == {"127.0.0.1"}          # PORT alone: loopback only
    finally:
        _stop(p)
    port = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "dhn", "monitor", "--web", f"0.0.0.0:{port}", "--run", str(out)],
                         cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_port(port, 60.0, p)
        assert _listen_addresses(port) == {"0.0.0.0"}            # only when asked for explicitly
    finally:
        _stop(p)
    for args, needle in ((["--web", "notaport", "--run", str(out)], "--web"),
                         (["--web", "8050", "--run", str(tmp_path / "nothing")], "summary.json"),
                         (["--web", "8050"], "--connect")):
        r = subprocess.run([sys.executable, "-m", "dhn", "monitor", *args], cwd=REPO, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("dhn: error:") and needle in err[0], (args, r.stderr)


def test_the_dashboard_declares_no_publisher():
    """The dashboard's code has no way to write to the bus: no publisher, put, delete or queryable anywhere."""
    src = "\n".join(f.read_text() for f in (REPO / "launch" / "web").glob("*.py"))
    for needle in ("declare_publisher", ".put(", ".delete(", "declare_queryable"):
        assert needle not in src, needle
