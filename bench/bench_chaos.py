"""Chaos soak of the swarm: `dhn swarm` (FQI, real data, one OS process per agent) at full speed for D simulated
days under a seeded fault schedule in simulated time, with malformed and unauthenticated traffic throughout.

    python bench/bench_chaos.py --days 1 --seed 0 --out DIR [--buildings 100] [--hosts 1]

The schedule (`fault_schedule`, from the seed alone): every simulated hour (--kill-every-quarters 4) SIGKILL
--kill-share (5 %) of the agent processes, never one of the control group (min(10, N // 2) agents), each
restarted at once by this bench with its own command line; the router killed once a simulated day; on day 1
the aggregator and the plant killed once each. The launcher restarts the router, the aggregator (journal) and
the plant (checkpoint) alone, the rest of the swarm staying up (launch/swarm_supervise.py). Meanwhile (--rate,
~100 messages/s) a client with an agent's stolen credentials publishes malformed bids and valve commands on its
keys, puts on keys it may not write (the router's ACL drops them) and sends malformed join queries; clients
without credentials keep trying to connect. Every simulated hour the RSS (/proc/PID/status VmRSS) of the
launcher, plant, aggregator, router and control-group agents is sampled.

Writes DIR/chaos.json (the schedule and the faults carried out per kind, quarters expected and recorded,
transitions, messages sent and dropped by kind, comfort per day, the RSS samples), DIR/chaos_rss.png and the
swarm's run folder DIR/run (summary.json, daily.csv, timeseries.npz, tuples.npz). Exit 0 when nothing was lost
(every quarter recorded once, with its transition) and no process of the run is left; 1 otherwise.
--hosts 2 (a host cut off in a network namespace) is not built.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import msgpack
import numpy as np

from dhn.bus.keys import Keys
from dhn.bus.messages import BusError, decode, encode
from dhn.bus.security import parse_ids
from dhn.bus.session import ZENOH_CONFIG_ENV, close_all, free_tcp_port, is_put, open_session
from dhn.launch.swarm import child_env
from dhn.launch.swarm_processes import ProcessSet, proc_alive, proc_cmdline, processes_with, rss_kb, terminate_all

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "belgium-2014"
SCHEMA = 1
STEPS_PER_QUARTER = 15          # the swarm's default 60 s dispatch interval
QUARTERS_PER_DAY = 96
NODES = {"plant": b"dhn.plant_sim.node", "aggregator": b"dhn.aggregator.node", "router": b"dhn.launch.router"}
AGENT = b"dhn.agents.node"
log = logging.getLogger("bench.chaos")


# ---------------------------------------------------------------------------------------------- the schedule
@dataclass(frozen=True)
class Fault:
    step: int                   # dispatch step (simulated time) at or after which it is carried out
    kind: str                   # "agent", "router", "aggregator", "plant"
    target: int | None = None   # the building whose agent process is killed (kind "agent")


@dataclass
class Schedule:
    control: list[int]          # buildings whose agents are never killed
    faults: list[Fault]         # in step order

    def counts(self) -> dict[str, int]:
        return dict(Counter(f.kind for f in self.faults))


def fault_schedule(seed: int, days: int, n_agents: int, kill_share: float = 0.05, kill_every_quarters: int = 4,
                   steps_per_quarter: int = STEPS_PER_QUARTER) -> Schedule:
    """The faults of a soak, from the seed alone: a kill round of max(1, round(kill_share * n)) distinct agents
    (outside the control group of min(10, n // 2)) in every interval of kill_every_quarters quarters but the
    first, at a random step in it; one router restart a day; on day 1 one aggregator and one plant kill. The
    router, aggregator and plant faults lie between the day's 2nd and 22nd hour, at least 2 hours apart."""
    if days < 1 or n_agents < 2 or kill_every_quarters < 1 or not 0.0 < kill_share <= 1.0:
        raise ValueError("days >= 1, n_agents >= 2, kill_every_quarters >= 1 and 0 < kill_share <= 1")
    rng = np.random.default_rng(seed)
    control = sorted(int(i) for i in rng.choice(n_agents, size=min(10, n_agents // 2), replace=False))
    killable = [i for i in range(n_agents) if i not in control]
    per_round = min(len(killable), max(1, round(kill_share * n_agents)))
    spd, every = QUARTERS_PER_DAY * steps_per_quarter, kill_every_quarters * steps_per_quarter
    last = days * spd - 2 * steps_per_quarter          # nothing in the last half hour: the run is ending
    faults: list[Fault] = []
    for start in range(every, days * spd, every):
        k = start + int(rng.integers(0, every))
        for i in rng.choice(killable, size=per_round, replace=False):
            if k < last:
                faults.append(Fault(k, "agent", int(i)))
    hour = 4 * steps_per_quarter
    for d in range(days):
        kinds = ["router", "aggregator", "plant"] if d == 0 else ["router"]
        while True:
            steps = sorted(int(x) for x in rng.integers(2 * hour, 22 * hour, size=len(kinds)))
            if all(b - a >= 2 * hour for a, b in zip(steps, steps[1:])):
                break
        order = rng.permutation(len(kinds))
        faults += [Fault(d * spd + steps[j], kinds[int(o)]) for j, o in enumerate(order)]
    faults.sort(key=lambda f: (f.step, f.kind, -1 if f.target is None else f.target))
    return Schedule(control, faults)


# ---------------------------------------------------------------------------------------------- processes
def _cmdline(pid: int) -> list[bytes]:
    return proc_cmdline(pid).split(b"\0")


def run_pids(markers: list[bytes]) -> dict[int, list[bytes]]:
    """{pid: argv} of the live processes (not this one) whose command line holds one of `markers`."""
    return {pid: _cmdline(pid) for m in markers for pid in processes_with(m)}


def hosted(argv: list[bytes]) -> list[int]:
    """The buildings an agent process was started for (its --want), [] if none."""
    if b"--want" not in argv:
        return []
    return parse_ids(argv[argv.index(b"--want") + 1].decode())


class Swarm:
    """The run's processes, found by their command lines (the endpoint and the prefix): roles, pids, kills."""

    def __init__(self, endpoint: str, prefix: str, launcher: subprocess.Popen):
        self.markers = [endpoint.encode(), prefix.encode()]
        self.launcher = launcher

    def pids(self) -> dict[int, list[bytes]]:
        return run_pids(self.markers)

    def node(self, role: str) -> int | None:
        got = [pid for pid, argv in self.pids().items() if NODES[role] in argv[:3]]
        return got[0] if len(got) == 1 else None

    def agents(self) -> dict[int, int]:
        """{building: pid} of the agent processes (one building each)."""
        return {i: pid for pid, argv in self.pids().items() if AGENT in argv[:3] for i in hosted(argv)}

    def rss(self, control: list[int]) -> dict[str, int | None]:
        """RSS (kB) of the launcher, plant, aggregator, router and the control-group agents."""
        out = {"launcher": rss_kb(self.launcher.pid)}
        for role in NODES:
            pid = self.node(role)
            out[role] = None if pid is None else rss_kb(pid)
        agents = self.agents()
        for i in control:
            out[f"agent-{i}"] = rss_kb(agents[i]) if i in agents else None
        return out


# ---------------------------------------------------------------------------------------------- the bus
class Observer:
    """A monitor session: the highest step seen, the quarter ends the plant sent, the agents' tokens."""

    def __init__(self, endpoint: str, keys: Keys, config: Path):
        self.keys, self.lock = keys, threading.Lock()
        self.k = -1
        self.readings = 0
        self.quarter_ends: Counter = Counter()
        self.token_puts: Counter = Counter()
        self.s = open_session(endpoint, timeout_s=30.0, config_file=config)
        self.ents = [self.s.declare_subscriber(keys.readings, self._on_readings),
                     self.s.liveliness().declare_subscriber(keys.alive_tcls, self._on_alive, history=True)]

    def _on_readings(self, x) -> None:
        try:
            m = decode(x.payload, "readings")
        except BusError:
            return
        with self.lock:
            self.readings += 1
            if not m["final"]:
                self.k = max(self.k, m["k"])
            if m["quarter_end"] is not None:
                self.quarter_ends[m["quarter_end"]["q"]] += 1

    def _on_alive(self, x) -> None:
        if is_put(x):
            with self.lock:
                self.token_puts[int(str(x.key_expr).rsplit("/", 1)[1])] += 1

    def close(self) -> None:
        close_all(self.s, self.ents)


def malformed(rng: np.random.Generator, kind: str, valid: bytes, n: int) -> bytes:
    """A payload that `decode(..., kind, n=n)` refuses: random bytes, a truncated message, or one field of a valid
    message given the wrong type."""
    while True:
        how = int(rng.integers(3))
        if how == 0:
            p = rng.bytes(int(rng.integers(1, 48)))
        elif how == 1:
            p = valid[:int(rng.integers(1, len(valid)))]
        else:
            d = msgpack.unpackb(valid)
            d[sorted(d)[int(rng.integers(len(d)))]] = ["x", -1.5, None, {"a": 1}][int(rng.integers(4))]
            p = msgpack.packb(d)
        try:
            decode(p, kind, n=n)
        except BusError:
            return p


class Traffic:
    """Hostile traffic at about `rate` messages/s until stopped (see the module docstring), counted by kind."""

    def __init__(self, endpoint: str, keys: Keys, stolen: Path, building: int, n: int, rate: float, seed: int):
        self.endpoint, self.keys, self.i, self.n, self.rate = endpoint, keys, building, n, rate
        self.rng = np.random.default_rng(seed + 7919)
        self.sent: Counter = Counter()
        self.stop = threading.Event()
        self.t0 = self.t1 = time.monotonic()
        self.s = open_session(endpoint, timeout_s=30.0, config_file=stolen)
        self.threads = [threading.Thread(target=self._insider, daemon=True),
                        threading.Thread(target=self._strangers, daemon=True)]

    def start(self) -> None:
        self.t0 = time.monotonic()
        for t in self.threads:
            t.start()

    def _insider(self) -> None:
        k, i, rng = self.keys, self.i, self.rng
        valid = {"bid": encode("bid", 0.0, k=1, id=i, mode="market", breaks=[0.5], levels=[1.0, 0.0]),
                 "valve": encode("valve", 0.0, k=1, id=i, open=True, mode="market"),
                 "join": encode("join", 0.0, count=1, client="mallory")}
        other = (i + 1) % self.n
        foreign = [k.clearing, k.setpoint, k.readings, k.plant_status, k.bid(other), k.valve(other)]
        t_next = time.monotonic()
        while not self.stop.is_set():
            t_next += 1.0 / self.rate
            self.stop.wait(max(0.0, t_next - time.monotonic()))
            r = rng.random()
            try:
                if r < 0.4:
                    self.s.put(k.bid(i), malformed(rng, "bid", valid["bid"], self.n))
                    self.sent["bid"] += 1
                elif r < 0.8:
                    self.s.put(k.valve(i), malformed(rng, "valve", valid["valve"], self.n))
                    self.sent["valve"] += 1
                elif r < 0.9:
                    list(self.s.get(k.join, payload=malformed(rng, "join", valid["join"], self.n), timeout=1.0))
                    self.sent["join"] += 1
                else:
                    self.s.put(foreign[int(rng.integers(len(foreign)))], rng.bytes(16))
                    self.sent["unauthorized"] += 1
            except Exception as e:           # the router restarting: the session reconnects by itself
                self.sent["failed"] += 1
                log.debug("traffic: %s", e)

    def _strangers(self) -> None:
        """Clients without credentials, one attempt every half second."""
        while not self.stop.is_set():
            try:
                open_session(self.endpoint, timeout_s=0.5, config_file=None).close()
                self.sent["unauthenticated_opened"] += 1
            except ConnectionError:
                self.sent["unauthenticated_refused"] += 1
            self.stop.wait(0.5)

    def close(self) -> None:
        self.stop.set()
        self.t1 = time.monotonic()
        for t in self.threads:
            t.join(10)
        self.s.close()

    def figures(self) -> dict:
        s = max(1e-9, self.t1 - self.t0)
        return {"sent": dict(self.sent), "seconds": s, "per_s": sum(self.sent.values()) / s}


# ---------------------------------------------------------------------------------------------- the soak
@dataclass
class Executed:
    """What the bench did: each fault with the step it was carried out at (None: missed)."""
    done: list[dict] = field(default_factory=list)
    others_lost: dict[str, list[int]] = field(default_factory=dict)   # node kills: other processes gone with it

    def counts(self) -> dict[str, int]:
        return dict(Counter(d["kind"] for d in self.done if d["at_step"] is not None))


class Chaos:
    """Carries out the schedule on a running swarm as the observer's step passes each fault's step."""

    def __init__(self, swarm: Swarm, obs: Observer, sched: Schedule, logs: Path):
        self.swarm, self.obs, self.sched = swarm, obs, sched
        self.ps = ProcessSet("chaos", logs, child_env())       # the restarted agents (stopped at the end)
        self.ex = Executed()
        self.next = 0
        self.restarts = 0
        self.checks: list[tuple[float, str, set[int]]] = []     # (when, node, pids that must still be alive)
        self.killed: set[int] = set()

    def due(self) -> list[Fault]:
        with self.obs.lock:
            k = self.obs.k
        out = []
        while self.next < len(self.sched.faults) and self.sched.faults[self.next].step <= k:
            out.append(self.sched.faults[self.next])
            self.next += 1
        return out

    def carry_out(self, f: Fault, k: int) -> None:
        ok = self._kill_agent(f.target) if f.kind == "agent" else self._kill_node(f.kind)
        self.ex.done.append({"step": f.step, "kind": f.kind, "target": f.target, "at_step": k if ok else None,
                             "wall": time.time()})
        print(f"chaos: step {k}: {f.kind}{'' if f.target is None else f' {f.target}'} "
              f"{'killed' if ok else 'NOT FOUND'}", file=sys.stderr, flush=True)

    def _kill_agent(self, i: int, wait_s: float = 30.0) -> bool:
        deadline = time.monotonic() + wait_s
        while (pid := self.swarm.agents().get(i)) is None:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.1)
        argv = [a.decode() for a in _cmdline(pid) if a]
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                env = dict(x.decode().split("=", 1) for x in f.read().split(b"\0") if b"=" in x)
            os.kill(pid, signal.SIGKILL)
        except (OSError, ProcessLookupError):
            return False
        self.killed.add(pid)
        self.restarts += 1
        self.ps.spawn(f"agent-{i}-{self.restarts}", argv, env=env)     # the same process, anew
        return True

    def _kill_node(self, role: str) -> bool:
        pid = self.swarm.node(role)
        if pid is None:
            return False
        others = set(self.swarm.pids()) - {pid}
        os.kill(pid, signal.SIGKILL)
        self.killed.add(pid)
        self.checks.append((time.monotonic() + 5.0, role, others))
        return True

    def check(self) -> None:
        """Node kills 5 s ago: every other process of the run (not killed by the bench since) still alive."""
        now = time.monotonic()
        for when, role, others in [c for c in self.checks if c[0] <= now]:
            self.checks.remove((when, role, others))
            lost = sorted(p for p in others - self.killed - {self.swarm.launcher.pid} if not proc_alive(p))
            self.ex.others_lost.setdefault(role, []).extend(lost)


def _swarm_cmd(a, endpoint: str, prefix: str, out: Path) -> list[str]:
    return [sys.executable, "-m", "dhn", "swarm", "--listen", endpoint, "--prefix", prefix, "--controller", "fqi",
            "--days", str(a.days), "--seed", str(a.seed), "--buildings", str(a.buildings), "--data", str(a.data),
            "--agents-per-process", "1", "--spawn", "exec", "--no-mpc", "--no-lmpc", "--no-bound", "--quiet",
            "--timeout", str(a.timeout), "--out", str(out)] + (["--keep-logs"] if a.keep_logs else [])


def _read_stderr(p: subprocess.Popen, lines: list[str], found: list[Path], ready: threading.Event) -> None:
    """Keep the launcher's stderr; `found`: the monitor's credentials it names (`dhn monitor ... --zenoh-config`)."""
    try:
        for line in p.stderr:
            lines.append(line)
            _, flag, path = line.partition("--zenoh-config ")
            if flag and not found:
                found.append(Path(path.strip()))
                ready.set()
    finally:
        ready.set()


def soak(a) -> dict:
    """Run the soak of options `a`; returns chaos.json's document."""
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    sched = fault_schedule(a.seed, a.days, a.buildings, a.kill_share, a.kill_every_quarters)
    endpoint, prefix = f"tcp/127.0.0.1:{free_tcp_port()}", f"chaos{uuid.uuid4().hex[:10]}"
    keys = Keys(prefix)
    os.environ.pop(ZENOH_CONFIG_ENV, None)           # the strangers have no credentials
    t0 = time.monotonic()
    p = subprocess.Popen(_swarm_cmd(a, endpoint, prefix, out / "run"), cwd=REPO, env=child_env(),
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    swarm = Swarm(endpoint, prefix, p)
    lines, found, ready = [], [], threading.Event()      # the launcher's stderr; where its credentials are
    threading.Thread(target=_read_stderr, args=(p, lines, found, ready), daemon=True).start()
    obs = traffic = chaos = None
    rss: list[dict] = []
    try:
        ready.wait(300)
        if not found:
            raise RuntimeError("the swarm did not say where its credentials are:\n" + "".join(lines)[-3000:])
        stolen = out / "logs" / "stolen-agent.json5"     # a copy: the launcher removes its own at the end
        stolen.write_bytes((found[0].parent / "agents-0.json5").read_bytes())
        stolen.chmod(0o600)
        obs = Observer(endpoint, keys, found[0])
        traffic = Traffic(endpoint, keys, stolen, 0, a.buildings, a.rate, a.seed)
        traffic.start()
        chaos = Chaos(swarm, obs, sched, out / "logs")
        hour = -1
        while p.poll() is None:
            for f in chaos.due():
                chaos.carry_out(f, obs.k)
            chaos.check()
            h = obs.k // (4 * STEPS_PER_QUARTER)
            if h > hour:
                hour = h
                rss.append({"hour": h, "wall_s": time.monotonic() - t0, **swarm.rss(sched.control)})
            time.sleep(0.02)
        p.wait()
    finally:
        for x in (traffic, obs):
            if x is not None:
                x.close()
        (out / "logs" / "stolen-agent.json5").unlink(missing_ok=True)    # no password left behind
        terminate_all([p], 60.0)        # only if still running (an error, Ctrl-C): the launcher stops its own
        if chaos is not None:
            chaos.ps.stop_all(grace_s=10.0)
    wall = time.monotonic() - t0
    left = _wait_gone(swarm, 30.0)
    doc = _report(a, sched, chaos.ex if chaos else Executed(), out / "run", obs, traffic, rss, left, wall)
    doc["launcher"] = {"exit_code": p.returncode, "stderr_tail": "".join(lines)[-3000:] if p.returncode else ""}
    doc["ok"] = doc["nothing_lost"] and not left and p.returncode == 0
    return doc


def _wait_gone(swarm: Swarm, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while (left := sorted(swarm.pids())) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def _records(run: Path, days: int) -> dict:
    """Quarters and transitions recorded in the run folder (timeseries.npz, tuples.npz, journal.sqlite)."""
    nq = days * QUARTERS_PER_DAY
    rec = {"quarters_expected": nq, "quarters_recorded": None, "transitions_recorded": None,
           "transitions_in_order_once": False, "tuples": None}
    if (run / "timeseries.npz").is_file():
        ts = np.load(run / "timeseries.npz")
        key = next((k for k in ts.files if k.endswith("__chp_kw") and not k.startswith("default")), None)
        if key is not None:
            rec["quarters_recorded"] = int(np.isfinite(ts[key]).sum())
    if (run / "tuples.npz").is_file():
        rec["tuples"] = int(len(np.load(run / "tuples.npz")["u"]))
    if (run / "journal.sqlite").is_file():
        db = sqlite3.connect(f"file:{run / 'journal.sqlite'}?mode=ro", uri=True)
        try:
            rows = db.execute("SELECT day, quarter FROM transitions ORDER BY seq").fetchall()
        finally:
            db.close()
        rec["transitions_recorded"] = len(rows)
        rec["transitions_in_order_once"] = rows == [(d, q) for d in range(days) for q in range(QUARTERS_PER_DAY)]
    return rec


def _rss_summary(rss: list[dict]) -> dict:
    """First and last RSS sample (kB) of each process, and the largest."""
    out = {}
    for name in sorted({k for r in rss for k in r} - {"hour", "wall_s"}):
        v = [r[name] for r in rss if r.get(name) is not None]
        if v:
            out[name] = {"start_kb": v[0], "end_kb": v[-1], "max_kb": max(v), "samples": len(v)}
    return out


def _report(a, sched: Schedule, ex: Executed, run: Path, obs, traffic, rss: list[dict], left: list[int],
            wall: float) -> dict:
    rec = _records(run, a.days)
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    sw = summary.get("swarm", {})
    nothing_lost = (rec["quarters_recorded"] == rec["quarters_expected"] == rec["tuples"]
                    and rec["transitions_recorded"] == rec["quarters_expected"] and rec["transitions_in_order_once"])
    restarts = {k: sw.get(f"{k}_restarts") for k in ("router", "aggregator", "plant")}
    restarts["agent"] = sum(1 for d in ex.done if d["kind"] == "agent" and d["at_step"] is not None)
    return {
        "schema": SCHEMA, "bench": "chaos", "days": a.days, "seed": a.seed, "buildings": a.buildings,
        "hosts": a.hosts, "kill_share": a.kill_share, "kill_every_quarters": a.kill_every_quarters,
        "rate_per_s": a.rate, "wall_s": wall, "nothing_lost": bool(nothing_lost), "processes_left": left,
        "faults": {"scheduled": sched.counts(), "carried_out": ex.counts(), "restarted": restarts,
                   "complete": ex.counts() == sched.counts(), "control_group": sched.control,
                   "schedule": [asdict(f) for f in sched.faults], "done": ex.done,
                   "other_processes_lost_with_a_node": ex.others_lost,
                   "agent_tokens_seen": dict(obs.token_puts) if obs else {}},
        "records": rec,
        "quarter_ends_on_the_bus": {"distinct": len(obs.quarter_ends), "sent_again": sum(
            c - 1 for c in obs.quarter_ends.values())} if obs else None,
        "messages": {**(traffic.figures() if traffic else {"sent": {}}), "dropped_malformed": sw.get("malformed"),
                     "note": "dropped counts are the last plant and aggregator processes' own"},
        "node_stats": {"plant": sw.get("plant"), "aggregator": sw.get("aggregator")},
        "comfort_per_day": [{k: row.get(k) for k in ("day", "date", "comfort_violation_kh", "min_air_c", "max_air_c",
                                                     "baseline_comfort_violation_kh")}
                            for row in summary.get("daily", [])],
        "rss_kb": rss, "rss_summary": _rss_summary(rss),
    }


def plot_rss(rss: list[dict], done: list[dict], path: Path) -> None:
    """RSS (MB) of each long-lived process over simulated hours, the node kills marked, as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 5))
    names = sorted({k for r in rss for k in r} - {"hour", "wall_s"})
    for name in names:
        pts = [(r["hour"], r[name] / 1024.0) for r in rss if r.get(name) is not None]
        if pts:
            agent = name.startswith("agent-")
            ax.plot(*zip(*pts), lw=0.8 if agent else 1.8, alpha=0.5 if agent else 1.0,
                    color="grey" if agent else None, label=None if agent and name != names[0] else
                    ("control agents" if agent else name))
    for d in done:
        if d["kind"] != "agent" and d["at_step"] is not None:
            ax.axvline(d["at_step"] / (4 * STEPS_PER_QUARTER), ls=":", color="k", lw=0.8)
            ax.annotate(f"{d['kind']} killed", (d["at_step"] / (4 * STEPS_PER_QUARTER), 0.97), rotation=90,
                        xycoords=("data", "axes fraction"), va="top", fontsize=7)
    ax.set_xlabel("simulated hour")
    ax.set_ylabel("RSS, MB")
    ax.set_title("chaos soak: RSS of the long-lived processes")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--hosts", type=int, choices=(1, 2), default=1)
    ap.add_argument("--buildings", type=int, default=100, help="buildings = agent processes (one agent each)")
    ap.add_argument("--kill-share", type=float, default=0.05, help="share of the agent processes killed per round")
    ap.add_argument("--kill-every-quarters", type=int, default=4, help="one agent kill round per this many quarters")
    ap.add_argument("--rate", type=float, default=100.0, help="hostile messages per second")
    ap.add_argument("--data", type=Path, default=DATA, help="the run's data folder (default: shared belgium-2014)")
    ap.add_argument("--timeout", type=float, default=None, help="give up after this many wall seconds")
    ap.add_argument("--keep-logs", action="store_true", help="keep the swarm's log folder (and its credentials)")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.hosts == 2:
        print("bench_chaos: --hosts 2 (a host cut off in a network namespace) is not built", file=sys.stderr)
        return 2
    try:
        fault_schedule(a.seed, a.days, a.buildings, a.kill_share, a.kill_every_quarters)
    except ValueError as e:
        print(f"bench_chaos: {e}", file=sys.stderr)
        return 2
    a.data = a.data.resolve()
    a.timeout = a.timeout or 4 * 3600.0 * a.days
    doc = soak(a)
    out = Path(a.out)
    (out / "chaos.json").write_text(json.dumps(doc, indent=1) + "\n")
    if doc["rss_kb"]:
        plot_rss(doc["rss_kb"], doc["faults"]["done"], out / "chaos_rss.png")
    r, f = doc["records"], doc["faults"]
    print(f"chaos soak: {a.buildings} agents, {a.days} day(s), {doc['wall_s']:.0f} s wall; quarters "
          f"{r['quarters_recorded']}/{r['quarters_expected']}, transitions {r['transitions_recorded']} "
          f"(each once: {r['transitions_in_order_once']}); faults scheduled {f['scheduled']}, carried out "
          f"{f['carried_out']}; processes left {len(doc['processes_left'])}; {'OK' if doc['ok'] else 'FAILED'}")
    return 0 if doc["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
