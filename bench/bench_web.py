"""Benchmark of the web dashboard (`dhn monitor --web`): does watching a swarm slow it down?

    python bench/bench_web.py [--buildings 100] [--days 1] [--runs 3] [--browsers 10]
                              [--screenshot docs/figures/dashboard.png] [--out bench/results/web_100.json]

Runs `dhn swarm --router` on a router of its own (random controller: a market clearing every step, one OS
process per agent, full speed) 2 x --runs times, alternating runs without viewers and runs with the dashboard
attached and --browsers pages open on it (each its own browser context of one headless Debian Chromium, driven by
Playwright), attached before the swarm starts. Both arms carry the same passive bus observer of this script,
which stamps the wall time each readings message arrives. Prints and writes:

* the swarm's cycle time per run (the plant's readings-to-readings median and p99, summary.json), each arm's
  mean and the run-to-run spread (min..max of the runs without viewers);
* the dashboard process's CPU (user + system time over the wall time between the first and the last readings,
  from /proc), in % of one core; the browsers' CPU likewise;
* the page's lag behind the bus: for every frame a page rendered (window.dhn.renders: step k, Date.now()),
  the render time minus the observer's arrival time of readings k; p50, p95, max over all pages.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from dhn.bus.session import wait_listening

REPO = Path(__file__).resolve().parents[1]
CLK = os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float) -> None:
    if not wait_listening(f"tcp/127.0.0.1:{port}", timeout_s):
        raise SystemExit(f"bench_web: nothing listens on 127.0.0.1:{port} after {timeout_s:.0f} s")


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (its own threads, not its children)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK


def _descendants(root: int) -> list[int]:
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _chromium_pids() -> list[int]:
    out = []
    for pid in _descendants(os.getpid()):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"chrom" in f.read().split(b"\0")[0]:
                    out.append(pid)
        except OSError:
            pass
    return out


class CpuMeter:
    """CPU seconds of a set of processes, summed over the pids seen (a pid's last reading counts when it exits)."""

    def __init__(self, pids_fn):
        self.pids_fn = pids_fn
        self.last: dict[int, float] = {}
        self.first: dict[int, float] = {}

    def sample(self) -> float:
        for pid in self.pids_fn():
            c = _cpu_s(pid)
            if c is not None:
                self.first.setdefault(pid, c)
                self.last[pid] = c
        return sum(self.last[p] - self.first[p] for p in self.last)


def _percentile(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, int(round(q / 100.0 * (len(xs) - 1)))))
    return xs[i]


def _log(msg: str) -> None:
    print(f"{time.strftime('%H:%M:%S')} bench_web: {msg}", file=sys.stderr, flush=True)


def one_run(i: int, viewers: bool, a, tmp: Path, pw_browser, screenshot: Path | None) -> dict:
    import msgpack

    from dhn.monitor.live import open_session
    _log(f"run {i}: swarm of {a.buildings}, {f'{a.browsers} browsers' if viewers else 'no viewers'}")
    prefix = f"bw{uuid.uuid4().hex[:8]}"
    port_r = _free_port()
    ep = f"tcp/127.0.0.1:{port_r}"
    out = tmp / f"run{i}"
    # a router of this script's (as bench_swarm.py), so that the dashboard and its pages are attached before
    # the swarm's first step; no credentials (the same in both arms)
    router = subprocess.Popen([sys.executable, "-m", "dhn.launch.router", "--listen", ep, "--run-id", prefix], cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_port(port_r, 60)
    session = open_session(ep, timeout_s=30)
    arrivals: dict[int, float] = {}
    newest = [-1]

    def on_readings(sample):
        t = time.time()
        k = msgpack.unpackb(sample.payload.to_bytes())["k"]
        arrivals.setdefault(k, t)
        newest[0] = max(newest[0], k)
    sub = session.declare_subscriber(f"{prefix}/plant/readings", on_readings)
    web = None
    pages, contexts = [], []
    web_cpu = chrome_cpu = None
    if viewers:
        port = _free_port()
        web = subprocess.Popen([sys.executable, "-m", "dhn", "monitor", "--connect", ep, "--prefix", prefix,
                                "--web", f"127.0.0.1:{port}"], cwd=REPO, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        _wait_port(port, 120)
        _log(f"run {i}: dashboard up, opening {a.browsers} pages")
        for _ in range(a.browsers):
            ctx = pw_browser.new_context(viewport={"width": 1300, "height": 1100})
            pg = ctx.new_page()
            pg.goto(f"http://127.0.0.1:{port}/", wait_until="commit")
            contexts.append(ctx)
            pages.append(pg)
        for pg in pages:
            pg.wait_for_function("window.dhn && window.dhn.source && window.dhn.source.readyState === 1",
                                 timeout=600_000)
        web_cpu = CpuMeter(lambda: [web.pid])
        chrome_cpu = CpuMeter(_chromium_pids)
    swarm = subprocess.Popen([sys.executable, "-m", "dhn", "swarm", "--router", ep, "--prefix", prefix, "--quiet",
                              "--timeout", "3600", "--buildings", str(a.buildings), "--days", str(a.days),
                              "--controller", "random", "--no-mpc", "--out", str(out)], cwd=REPO,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    threading.Thread(target=lambda: err_lines.extend(swarm.stderr), daemon=True).start()
    # the measured window: the first to the last readings (the swarm's run on the simulated clock)
    _log(f"run {i}: waiting for the swarm")
    t_first = c_web0 = c_chrome0 = t_last = c_web1 = c_chrome1 = None
    shot_taken = False
    n_steps = a.days * 1440
    while swarm.poll() is None:
        time.sleep(0.5)
        if viewers:
            cw, cc = web_cpu.sample(), chrome_cpu.sample()
            if t_first is None and newest[0] >= 0:
                t_first, c_web0, c_chrome0 = time.monotonic(), cw, cc
            if 0 <= newest[0] < n_steps:
                t_last, c_web1, c_chrome1 = time.monotonic(), cw, cc
            if screenshot is not None and not shot_taken and newest[0] >= 0.5 * n_steps:
                shot_taken = True
                try:
                    pages[0].screenshot(path=str(screenshot), full_page=True, timeout=300_000)
                    _log(f"run {i}: screenshot {screenshot} at step {newest[0]}")
                except Exception as e:     # a loaded machine: the run's numbers still count
                    _log(f"run {i}: no screenshot ({type(e).__name__}: {str(e)[:200]})")
    if swarm.returncode != 0:
        raise SystemExit(f"bench_web: the swarm exited with {swarm.returncode}:\n" + "".join(err_lines)[-3000:])
    _log(f"run {i}: swarm done")
    s = json.loads((out / "summary.json").read_text())
    sw = s["swarm"]
    row = {"run": i, "viewers": a.browsers if viewers else 0, "cycle_ms_median": sw["cycle_ms"]["median"],
           "cycle_ms_p99": sw["cycle_ms"]["p99"], "run_wall_s": sw.get("run_wall_s"), "steps": sw["cycle_ms"]["n"],
           "healthy": sw["aggregator"]["missed_bids"] == 0 and sw["plant"]["watchdog_valves"] == 0,
           "loadavg_1min_after": os.getloadavg()[0]}
    if viewers:
        wall = t_last - t_first
        row["dashboard_cpu_pct_of_core"] = 100.0 * (c_web1 - c_web0) / wall
        row["browsers_cpu_pct_of_core"] = 100.0 * (c_chrome1 - c_chrome0) / wall
        row["measured_wall_s"] = wall
        lags, frames, server_s, delivery_s, draw_s = [], 0, [], [], []
        got = dict(arrivals)
        for pg in pages:
            renders = pg.evaluate("window.dhn.renders")
            for k, ms, sent_s, _bus_s, _full, recv_ms in renders:
                if got and min(got.values()) <= ms / 1000.0 <= max(got.values()):
                    frames += 1
                if k is not None and k in got:
                    draw_s.append((ms - recv_ms) / 1000.0)    # of which: arrived -> drawn
                    lags.append(ms / 1000.0 - got[k])
                    server_s.append(sent_s - got[k])          # the dashboard's share: bus -> frame sent
                    delivery_s.append(ms / 1000.0 - sent_s)   # the page's: sent -> rendered
        row.update(frames_rendered=frames, frames_per_page_per_s=frames / len(pages) / wall,
                   lag_s_p50=_percentile(lags, 50), lag_s_p95=_percentile(lags, 95), lag_s_max=max(lags),
                   lag_samples=len(lags), server_s_p95=_percentile(server_s, 95),
                   delivery_s_p95=_percentile(delivery_s, 95), draw_s_p95=_percentile(draw_s, 95))
        for ctx in contexts:
            ctx.close()
        web.terminate()
        web.wait(30)
    sub.undeclare()
    session.close()
    router.terminate()
    router.wait(30)
    shutil.rmtree(out, ignore_errors=True)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--buildings", type=int, default=100)
    ap.add_argument("--days", type=int, default=1)
    ap.add_argument("--runs", type=int, default=3, help="runs per arm (alternated)")
    ap.add_argument("--browsers", type=int, default=10)
    ap.add_argument("--screenshot", type=Path, default=None,
                    help="a page's screenshot mid-run, from one more (unmeasured) viewer run after the others")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright
    tmp = Path(tempfile.mkdtemp(prefix="bench-web-"))
    rows = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium") or "/usr/bin/chromium",
                                         headless=True, args=["--no-sandbox"])
            for i in range(2 * a.runs):
                viewers = i % 2 == 1
                r = one_run(i, viewers, a, tmp, browser, None)
                rows.append(r)
                print(json.dumps(r), flush=True)
            if a.screenshot is not None:     # one more viewer run for the picture, outside the measured ones
                one_run(2 * a.runs, True, a, tmp, browser, a.screenshot)
            browser.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    none = [r["cycle_ms_median"] for r in rows if not r["viewers"]]
    view = [r["cycle_ms_median"] for r in rows if r["viewers"]]
    vr = [r for r in rows if r["viewers"]]
    res = {
        "buildings": a.buildings, "days": a.days, "runs_per_arm": a.runs, "browsers": a.browsers,
        "cores": os.cpu_count(),
        "cycle_ms_median_no_viewers": none, "cycle_ms_median_viewers": view,
        "mean_no_viewers": statistics.mean(none), "mean_viewers": statistics.mean(view),
        "spread_no_viewers": [min(none), max(none)], "spread_viewers": [min(view), max(view)],
        "viewers_within_spread": min(none) <= statistics.mean(view) <= max(none),
        "viewers_not_slower": statistics.mean(view) <= max(none),  # viewers may also speed it up (below the spread)
        "dashboard_cpu_pct_of_core": [r["dashboard_cpu_pct_of_core"] for r in vr],
        "browsers_cpu_pct_of_core": [r["browsers_cpu_pct_of_core"] for r in vr],
        "lag_s_p95": [r["lag_s_p95"] for r in vr], "lag_s_max": [r["lag_s_max"] for r in vr],
        "frames_per_page_per_s": [r["frames_per_page_per_s"] for r in vr],
        "runs": rows,
    }
    print(json.dumps({k: v for k, v in res.items() if k != "runs"}, indent=1))
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
