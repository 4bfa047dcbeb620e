"""The swarm under faults: single nodes killed and restarted alone while the rest stays up, and the chaos soak
(bench/bench_chaos.py) with its seeded fault schedule."""
from __future__ import annotations

import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

from dhn.bus.keys import Keys
from dhn.bus.messages import decode
from dhn.bus.session import close_all, open_session
from dhn.launch.swarm_processes import terminate_all
from tests.bus.test_access import _find_monitor_config
from tests.launch.test_swarm import _cmdline, _marker, _procs_with, _simulate, _swarm_cmd, _wait_gone, assert_same_daily
from tests.paths import REPO

pytestmark = [pytest.mark.xdist_group("test_chaos")]


def _bench():
    """bench/bench_chaos.py as a module (bench/ is no package)."""
    if "bench_chaos" not in sys.modules:
        spec = importlib.util.spec_from_file_location("bench_chaos", REPO / "bench" / "bench_chaos.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_chaos"] = module      # before it runs: dataclasses look their module up by name
        spec.loader.exec_module(module)
    return sys.modules["bench_chaos"]


def test_fault_schedule_is_the_seeds_and_spares_the_control_group():
    b = _bench()
    s = b.fault_schedule(3, 2, 20)
    assert s == b.fault_schedule(3, 2, 20) and s != b.fault_schedule(4, 2, 20)
    assert len(s.control) == 10 == len(set(s.control)) and s.control == sorted(s.control)
    hour, spd = 60, 1440
    agents = [f for f in s.faults if f.kind == "agent"]
    assert all(f.target not in s.control and 0 <= f.target < 20 for f in agents)
    rounds = Counter(f.step // hour for f in agents)
    assert set(rounds.values()) == {1}                   # one kill a simulated hour, not in the 1st nor the last
    assert sorted(rounds)[:46] == list(range(1, 47)) and max(rounds) <= 47 and max(f.step for f in agents) < 2850
    nodes = [f for f in s.faults if f.kind != "agent"]
    assert Counter(f.kind for f in nodes) == {"router": 2, "aggregator": 1, "plant": 1}
    assert {f.step // spd for f in nodes if f.kind != "router"} == {0}
    assert sorted(f.step // spd for f in nodes if f.kind == "router") == [0, 1]
    assert all(2 * hour <= f.step % spd < 22 * hour for f in nodes)
    day0 = sorted(f.step for f in nodes if f.step < spd)
    assert all(b_ - a_ >= 2 * hour for a_, b_ in zip(day0, day0[1:]))
    assert [f.step for f in s.faults] == sorted(f.step for f in s.faults)
    dense = b.fault_schedule(1, 1, 20, kill_share=0.1, kill_every_quarters=2)
    rounds = Counter(f.step // 30 for f in dense.faults if f.kind == "agent")
    assert set(rounds.values()) == {2} and len(rounds) >= 45
    small = b.fault_schedule(0, 1, 4)
    assert len(small.control) == 2 and {f.target for f in small.faults if f.kind == "agent"} <= \
        set(range(4)) - set(small.control)
    with pytest.raises(ValueError):
        b.fault_schedule(0, 0, 20)


def test_hostile_payloads_are_malformed_for_their_receivers():
    import numpy as np

    from dhn.bus.messages import BusError, encode
    b = _bench()
    rng = np.random.default_rng(0)
    valid = {"bid": encode("bid", 0.0, k=1, id=2, mode="market", breaks=[0.5], levels=[1.0, 0.0]),
             "valve": encode("valve", 0.0, k=1, id=2, open=True, mode="market"),
             "join": encode("join", 0.0, count=1, client="x")}
    for kind, v in valid.items():
        decode(v, kind, n=20)
        for _ in range(200):
            with pytest.raises(BusError):
                decode(b.malformed(rng, kind, v, 20), kind, n=20)


def _pid_of(prefix: str, module: bytes) -> int:
    pids = [q for q in _procs_with(prefix) if module in _cmdline(q)]
    assert len(pids) == 1, pids
    return pids[0]


@pytest.mark.slow
def test_aggregator_and_plant_each_killed_and_restarted_alone(tmp_path):
    """kill -9 the aggregator, later the plant, of a running 4-agent swarm: the launcher restarts each alone (the
    aggregator from its journal, the plant from its last quarter-end checkpoint, the aggregator going back to its
    journal's state there); the agents and the other node stay up, every quarter's transition is recorded once,
    and the day is the uninterrupted day bit for bit."""
    n = 4
    prefix = _marker()
    out = tmp_path / "swarm"
    cmd = _swarm_cmd(out, prefix, "--controller", "fqi", "--days", "1", "--buildings", str(n), "--no-mpc")
    ep = cmd[cmd.index("--listen") + 1]
    ks: list[int] = []
    lines: list[str] = []
    kills: dict[str, int] = {}
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        s = open_session(ep, timeout_s=30.0, config_file=_find_monitor_config(p, lines))
        sub = s.declare_subscriber(Keys(prefix).readings, lambda x: ks.append(decode(x.payload, "readings")["k"]))
        for name, module, at in (("aggregator", b"dhn.aggregator.node", 400), ("plant", b"dhn.plant_sim.node", 907)):
            while (not ks or max(ks) < at) and p.poll() is None:
                time.sleep(0.005)
            others = {q for q in _procs_with(prefix) if module not in _cmdline(q)}
            os.kill(_pid_of(prefix, module), signal.SIGKILL)
            kills[name] = max(ks)
            time.sleep(3.0)
            assert others <= set(_procs_with(prefix)), f"a process went away with the {name}"
        rc = p.wait(600)
        close_all(s, [sub])
    finally:
        terminate_all([p], 30.0)
    said = "".join(lines)
    assert rc == 0, said[-3000:]
    assert [said.count(f"restarting it from its {what}") for what in ("journal", "checkpoint")] == [1, 1], said[-2000:]
    sw = (summary := json.loads((out / "summary.json").read_text()))["swarm"]
    print("kills at steps", kills, "journal", sw["journal"], "plant", sw["plant"], "aggregator", sw["aggregator"])
    assert sw["aggregator_restarts"] == 1 and sw["plant_restarts"] == 1 and sw["router_restarts"] == 0
    assert sw["aggregator"]["rewinds"] == 1
    assert sw["plant"]["watchdog_valves"] == 0 and sw["plant"]["steps_without_clearing"] == 0
    db = sqlite3.connect(out / "journal.sqlite")
    rows = db.execute("SELECT day, quarter FROM transitions ORDER BY seq").fetchall()
    db.close()
    assert rows == [(0, q) for q in range(96)]
    assert len(np.load(out / "tuples.npz")["u"]) == 96
    ref = _simulate(tmp_path, "fqi", 1, n, mpc=False)
    assert_same_daily(ref["daily"], summary["daily"], rel=0.0)
    assert not _wait_gone(prefix)


@pytest.mark.slow
def test_chaos_soak_of_20_agents_loses_nothing(tmp_path):
    """bench/bench_chaos.py, 20 agents for one simulated day, two agents killed every half hour (and restarted),
    the router, the aggregator and the plant killed once each, hostile traffic throughout: every quarter is
    recorded once with its transition, the faults carried out are the schedule's, nothing is left running."""
    b = _bench()
    out = tmp_path / "chaos"
    args = ["--days", "1", "--seed", "1", "--buildings", "20", "--kill-share", "0.1", "--kill-every-quarters", "2"]
    r = subprocess.run([sys.executable, str(REPO / "bench" / "bench_chaos.py"), *args, "--out", str(out),
                        "--timeout", "1500"], cwd=REPO, capture_output=True, text=True, timeout=1800)
    print(r.stdout[-2000:])
    doc = json.loads((out / "chaos.json").read_text())
    assert r.returncode == 0, (r.stderr[-3000:], doc["launcher"])
    rec, f = doc["records"], doc["faults"]
    assert rec == {"quarters_expected": 96, "quarters_recorded": 96, "transitions_recorded": 96,
                   "transitions_in_order_once": True, "tuples": 96}
    sched = b.fault_schedule(1, 1, 20, kill_share=0.1, kill_every_quarters=2)
    assert f["schedule"] == [{"step": x.step, "kind": x.kind, "target": x.target} for x in sched.faults]
    assert f["carried_out"] == f["scheduled"] == sched.counts() and f["complete"]
    assert f["restarted"] == {"router": 1, "aggregator": 1, "plant": 1, "agent": sched.counts()["agent"]}
    assert all(not lost for lost in f["other_processes_lost_with_a_node"].values())
    assert doc["processes_left"] == [] and doc["nothing_lost"] and doc["ok"]
    prefix = json.loads((out / "run" / "run.json").read_text())["swarm"]["prefix"]
    assert not _wait_gone(prefix, 5.0)
    assert {"plant", "aggregator", "router", "launcher"} | {f"agent-{i}" for i in sched.control} \
        == set(doc["rss_summary"])
    assert all((out / "run" / name).is_file() for name in ("summary.json", "daily.csv", "timeseries.npz",
                                                          "tuples.npz"))
    assert (out / "chaos_rss.png").stat().st_size > 10_000
    sent = doc["messages"]["sent"]
    assert sum(sent.values()) > 50 * doc["wall_s"] * 0.5 and sent["unauthenticated_refused"] > 0
    assert sent.get("unauthenticated_opened", 0) == 0
