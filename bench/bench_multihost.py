"""1,000 agents on several hosts with concentrators: cycle latency and the same results as in-process.

Each "host" is a Linux network namespace with its own zenoh router, linked to the plant's router
by a veth pair (its own /30 subnet). On host h run its concentrator (one per host: the sum of the
bids of all its buildings) and its agent processes (`--agents-per-process` agents each), all
connected to the local router only; the plant and the aggregator (`--concentrators H`) run on the
root namespace's router. Per step only H curves go up and H awards come back across the hosts'
links (`--valves award`); `--valves agents` makes the plant wait for all agents' valve commands
instead. Needs root (ip netns).

    python bench/bench_multihost.py --buildings 1000 --hosts 4 --agents-per-process 100 --days 1

Prints the cycle latency (plant: readings k published -> step k+1 readings), the wall time, the
process count and the largest difference of the 15-minute series against the flat in-process run
(`dhn.engine.inprocess.run_arm`), and writes the figures as JSON with --json.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from dhn.bus.session import free_tcp_port, wait_listening
from dhn.launch.swarm import child_env
from dhn.launch.swarm_processes import terminate_all

REPO = Path(__file__).resolve().parents[1]


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


class Hosts:
    """H network namespaces, each joined to the root namespace by a veth pair on 10.<net>.<h>.0/30."""

    def __init__(self, count: int, tag: str, net: int = 231):
        self.count, self.tag, self.net = count, tag, net
        self.names = [f"dhn{tag}h{h}" for h in range(count)]
        self.made: list[str] = []

    def root_ip(self, h: int) -> str:
        return f"10.{self.net}.{h}.1"

    def ns_ip(self, h: int) -> str:
        return f"10.{self.net}.{h}.2"

    def up(self) -> None:
        for h, ns in enumerate(self.names):
            sh("ip", "netns", "add", ns)
            self.made.append(ns)
            outer, inner = f"vr{self.tag}{h}", f"vn{self.tag}{h}"
            sh("ip", "link", "add", outer, "type", "veth", "peer", "name", inner)
            sh("ip", "link", "set", inner, "netns", ns)
            sh("ip", "addr", "add", f"{self.root_ip(h)}/30", "dev", outer)
            sh("ip", "link", "set", outer, "up")
            sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{self.ns_ip(h)}/30", "dev", inner)
            sh("ip", "netns", "exec", ns, "ip", "link", "set", inner, "up")
            sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")

    def down(self) -> None:
        for h, ns in enumerate(self.made):
            subprocess.run(["ip", "link", "del", f"vr{self.tag}{h}"], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def plot_latency(cycle_ms: np.ndarray, out: dict, path: Path) -> None:
    """Histogram and cumulative distribution of the cycle latency (one step of the lockstep)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.hist(cycle_ms, bins=np.logspace(np.log10(max(cycle_ms.min(), 1.0)), np.log10(cycle_ms.max()), 60),
             color="tab:blue")
    ax1.set_xscale("log")
    ax1.set_xlabel("cycle latency, ms")
    ax1.set_ylabel("dispatch steps")
    for q, ls in ((50, "-"), (99, "--")):
        v = np.percentile(cycle_ms, q)
        ax1.axvline(v, color="k", ls=ls, lw=1, label=f"p{q} {v:.0f} ms")
    ax1.legend()
    x = np.sort(cycle_ms)
    ax2.plot(x, np.arange(1, x.size + 1) / x.size, color="tab:blue")
    ax2.axvline(100.0, color="tab:red", lw=1, label="target median 100 ms")
    ax2.set_xscale("log")
    ax2.set_xlabel("cycle latency, ms")
    ax2.set_ylabel("fraction of steps")
    ax2.legend(loc="lower right")
    fig.suptitle(f"{out['buildings']} agents ({out['agent_processes']} processes) on {out['hosts']} network "
                 f"namespaces with their own routers, {out['concentrators']} concentrators")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buildings", type=int, default=1000)
    ap.add_argument("--hosts", type=int, default=4)
    ap.add_argument("--agents-per-process", type=int, default=100)
    ap.add_argument("--days", type=int, default=1)
    ap.add_argument("--controller", default="random")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "belgium-2014",
                    help="data folder (its pipe catalog sizes a 1,000-building network; "
                         "the embedded one stops at DN100)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario file (e.g. from `dhn scenario`)")
    ap.add_argument("--valves", choices=("award", "agents"), default="award",
                    help="award: the plant steps on the concentrators' awards; agents: on every agent's valve command")
    ap.add_argument("--confirm", choices=("every", "change"), default="change",
                    help="with --valves award: agents confirm every valve each step, or only when it moves")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None, help="write the cycle-latency distribution here (PNG)")
    ap.add_argument("--keep-logs", action="store_true")
    a = ap.parse_args()
    if os.geteuid() != 0 or shutil.which("ip") is None:
        print("bench_multihost: needs root and iproute2 (ip netns)", file=sys.stderr)
        return 2
    n, k_per = a.buildings, a.agents_per_process
    blocks = [list(range(s, min(s + k_per, n))) for s in range(0, n, k_per)]
    per_host = [blocks[h::a.hosts] for h in range(a.hosts)]          # agent processes of each host
    if any(not b for b in per_host):
        print("bench_multihost: fewer agent processes than hosts", file=sys.stderr)
        return 2
    tag = uuid.uuid4().hex[:5]
    hosts = Hosts(a.hosts, tag)
    port = free_tcp_port()
    logs = Path(tempfile.mkdtemp(prefix="dhn-multihost-"))
    env = child_env()
    prefix = f"mh{tag}"
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str], ns: str | None = None) -> subprocess.Popen:
        cmd = ([] if ns is None else ["ip", "netns", "exec", ns]) + [sys.executable, "-m", *argv]
        p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=open(logs / f"{name}.log", "w"))
        procs.append(p)
        return p
    run = ["--prefix", prefix, "--controller", a.controller, "--days", str(a.days), "--run-id", prefix]
    run += ["--scenario", str(a.scenario.resolve())] if a.scenario else ["--buildings", str(n)]
    if a.data is not None and a.data.is_dir():
        run += ["--data", str(a.data.resolve())]
    t_wall = time.monotonic()
    try:
        hosts.up()
        root_ep = f"tcp/127.0.0.1:{port}"
        start("router-root", ["dhn.launch.router", "--listen", root_ep]
              + [x for h in range(a.hosts) for x in ("--listen", f"tcp/{hosts.root_ip(h)}:{port}")])
        assert wait_listening(root_ep, 20), "root router"
        for h, ns in enumerate(hosts.names):
            start(f"router-h{h}", ["dhn.launch.router", "--listen", f"tcp/{hosts.ns_ip(h)}:{port}",
                                   "--connect", f"tcp/{hosts.root_ip(h)}:{port}"], ns)
        time.sleep(1.0)
        how = ["--concentrators", str(a.hosts)] if a.valves == "award" else ["--apply", "agent"]
        plant = start("plant", ["dhn.plant_sim.node", "--connect", root_ep, *run, *how,
                                "--start-timeout", "600", "--result", str(logs / "plant.npz")])
        agg = start("aggregator", ["dhn.aggregator.node", "--connect", root_ep, *run, "--concentrators", str(a.hosts),
                                   "--result", str(logs / "aggregator.npz")])
        for h, ns in enumerate(hosts.names):
            ep = f"tcp/{hosts.ns_ip(h)}:{port}"
            ids = [i for b in per_host[h] for i in b]
            spec = ",".join(f"{b[0]}-{b[-1]}" for b in per_host[h])
            start(f"concentrator-h{h}", ["dhn.aggregator.concentrator_node", "--connect", ep, "--prefix", prefix,
                                         "--name", f"h{h}", "--buildings", spec, "--run-id", prefix], ns)
            start(f"agents-h{h}", ["dhn.agents.node", "--connect", ep, "--prefix", prefix, "--count", str(k_per),
                                   "--processes", str(len(per_host[h])), "--want", spec, "--total", str(len(ids)),
                                   "--join-timeout", "600", "--run-id", prefix]
                  + (["--clearing-from", f"h{h}"] if a.valves == "agents" else ["--valve-confirm", a.confirm]), ns)
        if plant.wait(3600 * a.days) != 0 or agg.wait(120) != 0:
            raise RuntimeError(f"the run failed; logs in {logs}:\n"
                               + (logs / "plant.log").read_text()[-2000:]
                               + (logs / "dhn.aggregator.log").read_text()[-2000:])
        wall = time.monotonic() - t_wall
    finally:
        terminate_all(procs, 15)
        hosts.down()
    from dhn.records import AGGREGATOR_RESULT, PLANT_RESULT, read_record
    rec = read_record(logs / "plant.npz", PLANT_RESULT)
    agg_rec = read_record(logs / "aggregator.npz", AGGREGATOR_RESULT)
    cyc = np.asarray(rec["cycle_s"]) * 1000.0
    from dhn.engine.inprocess import run_arm
    from dhn.engine.simulate import make_controller
    from dhn.plant_sim.catalog import load_data_and_scenario
    from dhn.plant_sim.plant import Plant
    inputs, scenario = load_data_and_scenario(a.data if a.data is not None and a.data.is_dir() else None,
                                              a.scenario, None if a.scenario else n)
    ref = run_arm(Plant(scenario, inputs, inputs.row_of(dt.date(2014, 1, 1)), seed=0),
                  make_controller(a.controller, "arbitrage", scenario, 0), a.days)
    diff = {key: float(np.max(np.abs(np.asarray(getattr(ref, key), float) - np.asarray(rec["series"][key], float))))
            for key in ("chp_kw", "mean_air_c", "min_air_c", "max_air_c", "priority")}
    out = {"buildings": n, "hosts": a.hosts, "valves": a.valves, "confirm": a.confirm,
           "agent_processes": len(blocks), "agents_per_process": k_per,
           "concentrators": a.hosts, "days": a.days, "cycle_ms_median": float(np.median(cyc)),
           "cycle_ms_p99": float(np.percentile(cyc, 99)), "cycle_ms_max": float(cyc.max()), "cycles": int(cyc.size),
           "wall_s": wall, "simulated_days_per_wall_hour": a.days * 3600.0 / rec["wall_time_s"],
           "startup_s": rec["startup_s"], "max_abs_difference_vs_inprocess": diff,
           "plant_stats": rec["stats"], "aggregator_stats": agg_rec["stats"],
           "load_average": os.getloadavg()}
    print(json.dumps(out, indent=1))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    if a.figure:
        plot_latency(cyc, out, a.figure)
    if not a.keep_logs:
        shutil.rmtree(logs, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
