"""`dhn swarm`: the distributed run equals `dhn simulate`, cleans up after itself, survives a dead aggregator;
the docker-compose deployment is well formed."""
from __future__ import annotations

import datetime as dt
import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from dhn.bus.session import free_tcp_port, wait_listening
from dhn.launch.swarm_processes import proc_cmdline, processes_with, rss_kb, terminate_all
from tests.paths import REPO

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_swarm")]

HEAVY_LIBS = ("/scipy/", "/scipy.libs/", "/sklearn/", "/scikit_learn.libs/", "/numba/", "/llvmlite/", "/matplotlib/",
              "/pandas/")


# ---------------------------------------------------------------------------------------------- helpers
def _marker() -> str:
    return f"swt{uuid.uuid4().hex[:10]}"


def _procs_with(marker: str) -> list[int]:
    """Pids of live processes whose command line contains `marker` (the test's own excluded)."""
    return processes_with(marker.encode())


_cmdline = proc_cmdline
_rss_kb = rss_kb


def _libs(pid: int) -> set[str]:
    try:
        with open(f"/proc/{pid}/maps") as f:
            return {line.split()[-1] for line in f if "/" in line}
    except OSError:
        return set()


def _wait_gone(marker: str, timeout_s: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    left = _procs_with(marker)
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _procs_with(marker)
    return left


def stop_processes(*procs: subprocess.Popen, grace_s: float = 15.0) -> None:
    """SIGTERM every process still running, wait up to grace_s for each, SIGKILL what is left."""
    terminate_all(procs, grace_s)


def _swarm_cmd(out: Path, prefix: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "dhn", "swarm", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--prefix", prefix,
            "--quiet", "--timeout", "900", "--out", str(out), *args]


def _simulate(tmp: Path, controller: str, days: int = 1, buildings: int | None = None, mpc: bool = True) -> dict:
    from dhn.engine.simulate import RunConfig, simulate
    out = tmp / f"ref-{controller}"
    simulate(RunConfig(controller=controller, objective="arbitrage", days=days, start=dt.date(2014, 1, 1), out=out,
                       buildings=buildings, progress=False, mpc=mpc))
    return json.loads((out / "summary.json").read_text())


def assert_same_daily(ref: list[dict], got: list[dict], rel: float = 1e-9) -> None:
    assert len(ref) == len(got)
    for a, b in zip(ref, got):
        assert a.keys() == b.keys()
        for k, v in a.items():
            w = b[k]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                assert w is not None and abs(v - w) <= rel * max(abs(v), 1e-12), (a["day"], k, v, w)
            else:
                assert v == w, (a["day"], k, v, w)


def _healthy(summary: dict) -> None:
    sw = summary["swarm"]
    stats = {"plant": sw["plant"], "aggregator": sw["aggregator"]}
    assert sw["all_agents_joined"], stats
    assert sw["plant"]["watchdog_valves"] == 0 and sw["plant"]["valve_mismatch"] == 0, stats
    assert sw["aggregator"]["missed_bids"] == 0 and sw["aggregator"]["thermostat_bids"] == 0, stats
    assert sw["malformed"] == {"plant": {}, "aggregator": {}}


# ---------------------------------------------------------------------------------------------- the main test
def test_swarm_100_agent_processes_match_simulate_and_leave_nothing_behind(tmp_path):
    """100 agent OS processes, random controller (a market every minute), one simulated day: the daily results
    equal `dhn simulate`'s, every agent process is light, and no process outlives the command."""
    prefix = _marker()
    out = tmp_path / "swarm"
    t0 = time.monotonic()
    p = subprocess.Popen(_swarm_cmd(out, prefix, "--controller", "random", "--days", "1"), cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    agents: list[int] = []
    rss, libs_checked = [], 0
    try:
        while p.poll() is None:
            if not agents:
                found = [q for q in _procs_with(prefix) if b"dhn.agents.node" in _cmdline(q)]
                if len(found) >= 101:   # the supervisor and its 100 agent processes
                    agents = found
            elif libs_checked < 3:
                time.sleep(2.0)         # well into the run
                for q in agents:
                    heavy = [lib for lib in _libs(q) if any(h in lib for h in HEAVY_LIBS)]
                    assert not heavy, heavy
                    r = _rss_kb(q)
                    if r:
                        rss.append(r)
                libs_checked += 1
            time.sleep(0.2)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(30)
    wall = time.monotonic() - t0
    assert p.returncode == 0, stderr[-4000:]
    assert len(agents) == 101 and libs_checked >= 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "swarm" and summary["agent_processes"] == 100 and summary["buildings"] == 100
    _healthy(summary)
    assert not _wait_gone(prefix), "processes left behind"
    ref = _simulate(tmp_path, "random")
    assert_same_daily(ref["daily"], summary["daily"])
    for f in ("summary.json", "daily.csv", "timeseries.npz"):
        assert (out / f).exists()
    a = np.load(out / "timeseries.npz")
    b = np.load(tmp_path / "ref-random" / "timeseries.npz")
    assert np.array_equal(a["random__chp_kw"], b["random__chp_kw"]) and np.array_equal(a["random__air_c"],
                                                                                      b["random__air_c"])
    print(f"\n100-agent swarm: {wall:.1f} s wall, start-up {summary['swarm']['startup_s']:.1f} s, cycle median "
          f"{summary['swarm']['cycle_ms']['median']:.1f} ms p99 {summary['swarm']['cycle_ms']['p99']:.1f} ms, "
          f"agent RSS max {max(rss) / 1024:.1f} MB")


def test_swarm_default_controller_with_packed_agents(tmp_path):
    """The default controller (no market: every agent's thermostat) with 3 agents per process."""
    prefix = _marker()
    out = tmp_path / "swarm"
    r = subprocess.run(_swarm_cmd(out, prefix, "--controller", "default", "--buildings", "10",
                                  "--agents-per-process", "3"), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["agent_processes"] == 4 and summary["swarm"]["agents_per_process"] == 3
    _healthy(summary)
    assert not _wait_gone(prefix)
    assert_same_daily(_simulate(tmp_path, "default", buildings=10)["daily"], summary["daily"])


@pytest.mark.parametrize("path", [("--valve-timing", "prompt"), ("--apply", "agent")])
def test_swarm_valve_paths_give_the_same_run(tmp_path, path):
    """Agents publishing their valve commands on the clearing itself, or the plant waiting for every command
    (instead of stepping on the clearing's award): the same trajectory."""
    prefix = _marker()
    out = tmp_path / "swarm"
    r = subprocess.run(_swarm_cmd(out, prefix, "--controller", "random", "--buildings", "10", *path), cwd=REPO,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    _healthy(summary)
    assert summary["swarm"]["valve_timing"] == "prompt" and summary["swarm"]["plant"]["valve_commands"] == 14400
    assert not _wait_gone(prefix)
    assert_same_daily(_simulate(tmp_path, "random", buildings=10)["daily"], summary["daily"])


def test_swarm_fqi_refits_daily_like_simulate(tmp_path):
    """fqi over two days (the aggregator node refits at the second midnight); the default yardstick is computed
    in-process; results and recorded transitions equal `dhn simulate`'s."""
    prefix = _marker()
    out = tmp_path / "swarm"
    r = subprocess.run(_swarm_cmd(out, prefix, "--controller", "fqi", "--days", "2", "--buildings", "10", "--no-mpc",
                                  "--spawn", "exec"), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    _healthy(summary)
    assert summary["arms"] == ["default", "rule", "lmpc", "fqi"] and len(summary["fit_log"]) == 1
    ref = _simulate(tmp_path, "fqi", days=2, buildings=10, mpc=False)
    assert_same_daily(ref["daily"], summary["daily"])
    a, b = np.load(out / "tuples.npz"), np.load(tmp_path / "ref-fqi" / "tuples.npz")
    for k in ("x", "u", "c", "x_next", "day"):
        assert np.array_equal(a[k], b[k]), k
    assert not _wait_gone(prefix)


@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_swarm_interrupted_leaves_no_process(tmp_path, how):
    """Ctrl-C stops every process the launcher started (exit 130); a killed launcher's children die with it."""
    prefix = _marker()
    p = subprocess.Popen(_swarm_cmd(tmp_path / "swarm", prefix, "--buildings", "6", "--realtime", "120"), cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            procs = _procs_with(prefix)
            if sum(b"dhn.agents.node" in _cmdline(q) for q in procs) >= 7 and any(
                    b"dhn.plant_sim.node" in _cmdline(q) for q in procs):
                break
            time.sleep(0.2)
        time.sleep(3.0)
        assert p.poll() is None, p.communicate()[1][-3000:]
        p.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGKILL)
        p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
    if how == "SIGINT":
        assert p.returncode == 130
    assert not _wait_gone(prefix, 20.0), "processes left behind"
    assert not (tmp_path / "swarm" / "summary.json").exists()


# ---------------------------------------------------------------------------------------------- failover
def test_agents_fail_over_to_their_thermostats_and_back(tmp_path):
    """The aggregator dies: the plant goes on (bounded waits), the agents switch to their hysteresis thermostats
    after 2 dispatch intervals without a clearing; a new aggregator joins and they return to the market."""
    from dhn.bus.keys import Keys
    from dhn.bus.messages import decode
    from dhn.bus.session import open_session
    from dhn.launch.swarm import child_env
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    prefix = _marker()
    env = child_env()
    run = ["--connect", ep, "--prefix", prefix, "--controller", "random", "--days", "1", "--buildings", "4",
           "--run-id", prefix]
    procs = []

    def start(*argv):
        q = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                             stderr=open(tmp_path / f"{argv[0]}.{len(procs)}.log", "w"))
        procs.append(q)
        return q
    modes: dict[int, set] = {}
    ks: list[int] = []
    try:
        start("dhn.launch.router", "--listen", ep, "--run-id", prefix)
        assert wait_listening(ep, 20)
        s = open_session(ep)
        keys = Keys(prefix)

        def on_valve(x):
            m = decode(x.payload, "valve")
            modes.setdefault(m["k"], set()).add(m["mode"])
        subs = [s.declare_subscriber(keys.valves, on_valve),
                s.declare_subscriber(keys.readings, lambda x: ks.append(decode(x.payload, "readings")["k"]))]
        plant = start("dhn.plant_sim.node", *run, "--agent-timeout", "0.3", "--realtime", "3000",
                      "--result", str(tmp_path / "plant.npz"))
        agg = start("dhn.aggregator.node", *run, "--result", str(tmp_path / "agg1.npz"))
        start("dhn.agents.node", "--connect", ep, "--prefix", prefix, "--processes", "4", "--run-id", prefix)

        def wait_k(k, timeout=120):
            t = time.monotonic() + timeout
            while (not ks or ks[-1] < k) and time.monotonic() < t:
                time.sleep(0.02)
            assert ks and ks[-1] >= k, f"stuck before step {k}"
        wait_k(30)
        agg.send_signal(signal.SIGKILL)
        k_dead = ks[-1]
        wait_k(k_dead + 40)
        agg2 = start("dhn.aggregator.node", *run)
        k_restart = ks[-1]
        plant.wait(300)
        assert plant.returncode == 0
        agg2.wait(60)
        for x in subs:
            x.undeclare()
        s.close()
    finally:
        stop_processes(*procs)
    from dhn.records import PLANT_RESULT, read_record
    rec = read_record(tmp_path / "plant.npz", PLANT_RESULT)
    st = rec["stats"]
    # two intervals on the watchdog (no clearing, agents not yet in failover), at most one more at each switch
    assert 2 * 4 <= st["watchdog_valves"] <= 4 * 4, st
    assert st["steps_without_clearing"] >= 40
    thermo = [k for k, m in modes.items() if "thermostat" in m]
    assert thermo and min(thermo) >= k_dead and min(thermo) <= k_dead + 4
    after = [k for k, m in modes.items() if k > k_restart and m == {"market"}]
    assert after and max(modes) in after, "the agents did not return to the market"
    assert agg2.returncode == 0
    assert not _wait_gone(prefix)
