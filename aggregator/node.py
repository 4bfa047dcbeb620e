"""The swarm's aggregator node: the controller (setpoint each quarter) and the market (clearing each dispatch step).

    python -m dhn.aggregator.node --connect tcp/127.0.0.1:7447 [run options] --result aggregator.npz

Per readings message k from the plant it makes exactly the calls engine.inprocess.run_arm makes
into aggregator.logic.AggregatorLogic (end_quarter / end_day / begin_day / begin_quarter at the
quarter boundaries, then dispatch), with the bids of the live agents assembled in building order.
It waits for the bid of every live agent (liveliness tokens `<prefix>/alive/tcl/<id>`), but at
most --bid-timeout seconds: a dead or silent agent is left out of the clearing and counted.

The same readings twice (the plant sends them again after an outage) get the same messages again. Readings of
an earlier quarter start (a plant restarted alone from its checkpoint) take the node back to its journal's
state after the step before, the later records forgotten, so that every transition is recorded once.
"""
from __future__ import annotations

import argparse
import logging
import queue
import re
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dhn.agents.bids import BidCurve
from dhn.agents.tcl import valve_open
from dhn.aggregator.concentrator import concentrate
from dhn.aggregator.factory import make_controller
from dhn.aggregator.fqi import FittedQIteration
from dhn.aggregator.journal import Journal, JournalError, restore_checkpoint, snapshot
from dhn.aggregator.logic import AggregatorLogic
from dhn.aggregator.plugins import check_resumable, resumable
from dhn.bus.keys import Keys
from dhn.bus.messages import BusError, Malformed, decode, encode, safe_callback
from dhn.bus.node_cli import add_run_args
from dhn.bus.readings import Readings
from dhn.bus.session import NodeOptionError, close_all, env_default, is_put, open_node_session, report_node_error
from dhn.clock import QUARTER_S
from dhn.errors import DhnError
from dhn.plant_sim.node_args import setup_node
from dhn.plant_sim.world import forecast_provider, resolve_information
from dhn.records import AGGREGATOR_RESULT, write_record
from dhn.substation import SUBSTATION_MAX_FLOW_KG_S

log = logging.getLogger("dhn.aggregator")
LATE_KEPT = 32
"""Dispatch steps back for which late bids are kept (a plant restarted from its checkpoint replays up to 15)."""


class AggregatorNode:
    def __init__(self, session, keys: Keys, logic, n: int, bid_timeout_s: float = 5.0, plant_timeout_s: float = 900.0,
                 journal=None, resumed=None, concentrators: int = 0, rebuild=None):
        self.s = session
        self.rebuild = rebuild          # () -> a fresh AggregatorLogic of the run (to go back to a journal state)
        self._last: tuple[int, list[tuple[str, bytes]]] | None = None   # the last step handled and what it sent
        self._rewind_k: int | None = None    # readings of this earlier step came in and are not handled yet
        self._late: dict[int, dict[int, tuple[str, float, float]]] = {}   # bids of steps cleared already
        self.concentrators = concentrators   # > 0: clear on this many concentrators' curves (hierarchical)
        self.curves: dict[int, dict[str, dict]] = {}
        self.conc_alive: set[str] = set()
        self._conc_seen = False
        self.journal = journal          # aggregator.journal.Journal: every step recorded before its messages go out
        self.resumed = resumed          # the Checkpoint this node was restored from (None: a fresh start)
        self._out: list[tuple[str, bytes]] = []
        self.keys = keys
        self.logic = logic
        self.n = n
        self.bid_timeout_s = bid_timeout_s
        self.plant_timeout_s = plant_timeout_s
        self.malformed = Malformed("aggregator")
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.readings_q: queue.SimpleQueue = queue.SimpleQueue()
        self.bids: dict[int, dict[int, tuple[str, float, float]]] = {}
        self.alive: set[int] = set()
        self.dead: set[int] = set()
        self.want_k = -1
        self.pending: set[int] = set()
        self.k = 0
        self.started = False
        self.stats = {"clearings": 0, "missed_bids": 0, "steps_with_missing_bids": 0, "thermostat_bids": 0,
                      "late_bids": 0, "resumes": 0, "messages_resent": 0, "steps_missed": 0,
                      "readings_repeated": 0, "rewinds": 0}
        if resumed is not None:
            self.started = True
            self.k = resumed.step + 1
            self.stats["resumes"] = 1
            self._last = (resumed.step, [tuple(x) for x in resumed.messages])
        self._missing = 0               # bids (or curves' bids) missing from the last clearing
        self._same_day = False          # resumed after a gap within the journal's day: that day is open already
        self.pub_clearing = self.pub_setpoint = self.pub_status = None   # declared by declare()
        self._entities = []

    def declare(self) -> None:
        import zenoh
        k, s = self.keys, self.s
        block = zenoh.CongestionControl.BLOCK
        self.pub_clearing = s.declare_publisher(k.clearing, congestion_control=block)
        self.pub_setpoint = s.declare_publisher(k.setpoint, congestion_control=block)
        self.pub_status = s.declare_publisher(k.aggregator_status)
        lv = s.liveliness()
        self._entities.append(lv.declare_subscriber(k.alive_tcls, safe_callback(self.on_alive, self.malformed,
                                                                                "liveliness"), history=True))
        if self.concentrators:      # hierarchical: the concentrators' curves instead of every bid
            self._entities.append(lv.declare_subscriber(k.alive_concentrators, safe_callback(
                self.on_alive_concentrator, self.malformed, "liveliness"), history=True))
            self._entities.append(s.declare_subscriber(k.concentrator_curves, safe_callback(
                self.on_curve, self.malformed, "curve")))
        else:
            self._entities.append(s.declare_subscriber(k.bids, safe_callback(self.on_bid, self.malformed, "bid")))
        self._entities.append(s.declare_subscriber(k.readings, safe_callback(self.on_readings, self.malformed,
                                                                             "readings")))
        self._entities.append(s.declare_subscriber(k.plant_status, safe_callback(self.on_plant_status,
                                                                                 self.malformed, "plant_status")))
        self._entities.append(lv.declare_token(k.alive_aggregator))

    # ------------------------------------------------------------------ hierarchical aggregation
    def on_curve(self, sample) -> None:
        """A concentrator's summed bid curve for step k."""
        m = decode(sample.payload, "curve")
        name = self.keys.concentrator_of(sample.key_expr)
        if m["name"] != name:
            raise BusError(f"curve: name {m['name']!r} does not match key {sample.key_expr}")
        try:
            BidCurve(tuple(m["breaks"]), tuple(m["levels"]))
        except ValueError as e:
            raise BusError(f"curve: {e}") from None
        with self.cond:
            if m["k"] < self.k:
                self.stats["late_bids"] += 1
                return
            self.curves.setdefault(m["k"], {})[name] = m
            self.cond.notify_all()

    def on_alive_concentrator(self, sample) -> None:
        name = self.keys.concentrator_of(sample.key_expr)
        with self.cond:
            (self.conc_alive.add if is_put(sample) else self.conc_alive.discard)(name)
            self.cond.notify_all()

    def collect_curves(self, k: int):
        """(sum of the live concentrators' curves of step k, market bids in it, bids missing), waiting at most
        twice --bid-timeout (each concentrator waits --bid-timeout for its agents); at the first step also for
        the expected number of concentrators to come up."""
        with self.cond:
            if not self._conc_seen:
                self.cond.wait_for(lambda: len(self.conc_alive) >= self.concentrators or self.stop.is_set(),
                                   self.plant_timeout_s)
                self._conc_seen = True

            def done():
                got = self.curves.get(k, {})
                return all(c in got for c in self.conc_alive) or self.stop.is_set()
            if not done():
                self.cond.wait_for(done, 2.0 * self.bid_timeout_s)
            got = self.curves.pop(k, {})
            absent = sorted(c for c in self.conc_alive if c not in got)
            for old in [j for j in self.curves if j <= k]:
                del self.curves[old]
            self._advance(k)
        names = sorted(got, key=_natural)
        curve = concentrate([BidCurve(tuple(got[c]["breaks"]), tuple(got[c]["levels"])) for c in names])
        missing = sum(got[c]["missing"] for c in names)
        if absent:
            self.stats["steps_with_missing_bids"] += 1
            log.warning("aggregator: step %d cleared without the curves of %s", k, absent)
        self.stats["missed_bids"] += missing
        self.stats["thermostat_bids"] += sum(got[c]["thermostat"] for c in names)
        self._missing = missing
        return curve, sum(got[c]["bids"] for c in names)

    # ------------------------------------------------------------------ callbacks
    def on_readings(self, sample) -> None:
        m = decode(sample.payload, "readings", n=self.n)   # n: this plant's
        with self.cond:
            if not m["final"] and m["k"] < self.k - 1:
                # a plant gone back to a checkpoint: its agents' bids for these steps are not late (and a
                # clearing still under way for the old step does not move the mark up again)
                self.k = self._rewind_k = m["k"]
                self.bids.setdefault(m["k"], {}).update(self._late.get(m["k"], {}))
                self._late.clear()
        self.readings_q.put(m)

    def _advance(self, k: int) -> None:
        """Step k is cleared: bids for it are late from now on (called under cond)."""
        if self._rewind_k is None:
            self.k = k + 1

    def on_bid(self, sample) -> None:
        m = decode(sample.payload, "bid", n=self.n)     # id < n
        i, k = m["id"], m["k"]
        if self.keys.building_of(sample.key_expr, self.n) != i:
            raise BusError(f"bid: id {i} does not match key {sample.key_expr}")
        if m["mode"] == "market" and (len(m["breaks"]) != 1 or m["levels"][1] != 0.0):
            raise BusError("bid: this aggregator clears single-step TCL bids (one break, levels [L_d, 0])")
        entry = (m["mode"], m["breaks"][0], m["levels"][0]) if m["mode"] == "market" else (m["mode"], 0.0, 0.0)
        with self.cond:
            if k < self.k:
                self.stats["late_bids"] += 1
                # kept a while: after a plant's restart its readings may reach this node after their bids
                self._late.setdefault(k, {})[i] = entry
                for old in [j for j in self._late if j < self.k - LATE_KEPT]:
                    del self._late[old]
                return
            self.bids.setdefault(k, {})[i] = entry
            if k == self.want_k and i in self.pending:
                self.pending.discard(i)
                if not self.pending:
                    self.cond.notify_all()

    def on_alive(self, sample) -> None:
        i = self.keys.building_of(sample.key_expr, self.n)   # BusError for a building that does not exist
        with self.cond:
            if is_put(sample):
                self.alive.add(i)
                self.dead.discard(i)
            else:
                self.alive.discard(i)
                self.dead.add(i)
                if i in self.pending:
                    self.pending.discard(i)
                    if not self.pending:
                        self.cond.notify_all()

    def on_plant_status(self, sample) -> None:
        m = decode(sample.payload, "plant_status", n=self.n)
        if m["state"] == "stopped":
            self.stop.set()
            self.readings_q.put(None)

    # ------------------------------------------------------------------ per step
    def publish_status(self, state: str) -> None:
        fits = len(getattr(self.logic.controller, "fit_log", []))
        self.pub_status.put(encode("aggregator_status", self.k * self.logic.dispatcher.pi.dt_s, state=state,
                                   k=self.k, controller=str(self.logic.controller.name), fits=fits))

    def collect_bids(self, k: int, unhosted: list[int]) -> dict[int, tuple[str, float, float]]:
        """The bids for step k of every live agent, waiting at most bid_timeout_s."""
        with self.cond:
            # exactly the buildings the plant saw hosted when it published step k: a newcomer whose token came
            # later joins the market at k+1, whatever the timing of its first bid (no wait, no race)
            no_agent = set(unhosted)
            # `dead`: tokens this node saw go that the plant still counted as hosted. Once the plant lists a
            # building as unhosted its view has caught up: forget it, so that a replacement agent the plant sees
            # before this node does is waited for (otherwise its award is '-' and the plant waits in vain for a
            # command the deferred agent only sends on the next readings)
            self.dead -= no_agent
            expect = {i for i in range(self.n) if i not in no_agent and i not in self.dead}
            got = self.bids.get(k, {})
            self.pending = {i for i in expect if i not in got}
            self.want_k = k
            if self.pending:
                self.cond.wait_for(lambda: not self.pending or self.stop.is_set(), self.bid_timeout_s)
            if self.pending:
                self.stats["missed_bids"] += len(self.pending)
                self.stats["steps_with_missing_bids"] += 1
                log.warning("aggregator: step %d cleared without the bids of %s", k, sorted(self.pending)[:10])
            missing = len(self.pending)
            self.pending = set()
            self.want_k = -1
            got = {i: b for i, b in self.bids.pop(k, {}).items() if i not in no_agent}
            for old in [j for j in self.bids if j <= k]:
                del self.bids[old]
            self._advance(k)
        self._missing = missing
        return got

    def _begin_quarter(self, m: dict, r: Readings) -> None:
        logic = self.logic
        sp = logic.begin_quarter(m["quarter"], r)
        row = logic.start_row + m["day"] * 96 + m["quarter"]
        self._out.append(("setpoint", encode("setpoint", m["t"], k=m["k"], day=m["day"], quarter=m["quarter"],
                                              market=logic.uses_market, setpoint_kw=None if sp is None else float(sp),
                                              price_eur_mwh=float(logic.inputs.price_eur_mwh[row]),
                                              lambda_eur_mwh=float(logic.lam_all[row]))))

    def handle(self, m: dict) -> bool:
        """One readings message; False when the run is over."""
        logic = self.logic
        r = Readings(air_c=np.array(m["air_c"]), outdoor_c=m["outdoor_c"], supply_c=m["supply_c"],
                     return_c=m["return_c"], chp_kw=m["chp_kw"], chp_delta_t_k=m["chp_delta_t_k"])
        k, t = m["k"], m["t"]
        qe = m["quarter_end"]
        if qe is not None and self.started:
            logic.end_quarter(qe["quarter"], qe["mean_kw"], r)
            if qe["day_peak_kw"] is not None:
                logic.end_day(qe["day_peak_kw"], r.air_c)
        if m["final"]:
            return False
        if not self.started and not m["quarter_start"]:
            # joining a run in progress (a restarted aggregator): open the current day and quarter
            log.warning("aggregator: joining the run at step %d (day %d, quarter %d)", k, m["day"], m["quarter"])
            if not self._same_day:
                logic.begin_day(m["day"], r.air_c)
            self._begin_quarter(m, r)
        self.started = True
        if m["quarter_start"]:
            if m["quarter"] == 0:
                self.publish_status("fitting")
                logic.begin_day(m["day"], r.air_c)
                self.publish_status("running")
            self._begin_quarter(m, r)
        if logic.uses_market:
            if self.concentrators:
                curve, n_bids = self.collect_curves(k)
                p = logic.dispatch_curve(r, curve)
                # no award here: the concentrators award their streets (or each agent applies the priority)
                award = "-" * self.n
            else:
                got = self.collect_bids(k, m["unhosted"])
                ids = sorted(i for i, b in got.items() if b[0] == "market")
                self.stats["thermostat_bids"] += len(got) - len(ids)
                corner = np.array([got[i][1] for i in ids], dtype=float)
                flow = np.array([got[i][2] for i in ids], dtype=float)
                p = logic.dispatch(r, corner, flow)
                marks = ["-"] * self.n
                for i, o in zip(ids, valve_open(corner, flow, p).tolist()):
                    marks[i] = "1" if o else "0"
                award, n_bids = "".join(marks), len(ids)
            sp = logic.setpoint_kw
            self._out.append(("clearing", encode("clearing", t, k=k, priority=float(p),
                                                  setpoint_kw=None if sp is None else float(sp),
                                                  flow_target_kg_s=float(logic.dispatcher.last_flow_target),
                                                  bids=n_bids, missing=self._missing, award=award)))
            self.stats["clearings"] += 1
        else:
            with self.cond:
                self._advance(k)
        return True

    def _publish(self, out: list[tuple[str, bytes]]) -> None:
        for kind, payload in out:
            (self.pub_setpoint if kind == "setpoint" else self.pub_clearing).put(payload)

    def step(self, m: dict) -> bool:
        """One readings message: the logic's calls, the journal's record of them, then the messages."""
        if self._last is not None and not m["final"] and m["k"] <= self._last[0]:
            with self.cond:
                self._rewind_k = None
            if m["k"] == self._last[0]:
                # the plant sent the same step again (it waits on a step this node, or the one before it
                # restarted from the journal, finished): the same answer
                self._publish(self._last[1])
                self.stats["readings_repeated"] += 1
                self.stats["messages_resent"] += len(self._last[1])
                return True
            self.resumed = None
            self._rewind(m)
        ck = self.resumed
        if ck is not None:
            self.resumed = None
            if m["k"] > ck.step + 1:
                self._rejoin_after_gap(m, ck)
        logic = self.logic
        ctl = logic.controller
        tuples = getattr(ctl, "tuples", None)
        n_before = len(tuples) if tuples is not None else 0
        model_before = getattr(ctl, "model", None)
        self._out = []
        go_on = self.handle(m)
        if self.journal is not None:
            new = []
            if tuples is not None and len(tuples) > n_before:
                qe = m["quarter_end"]
                for j in range(n_before, len(tuples)):
                    new.append((tuples.x[j], tuples.u[j], tuples.c[j], tuples.power_kw[j], tuples.x_next[j],
                                tuples.day[j], -1 if qe is None else qe["quarter"]))
            model = getattr(ctl, "model", None)
            # the policy table holds fitted Q-iterations (another controller's model is its own business)
            policy = (logic.day, model) if model is not model_before and isinstance(model, FittedQIteration) \
                else None
            self.journal.commit_step(m["k"], m["day"], m["quarter"], self._is_quarter_end(m), snapshot(logic),
                                     self._out, new, policy)
        self._last = (m["k"], list(self._out))
        self._publish(self._out)
        return go_on

    def _rewind(self, m: dict) -> None:
        """Readings of a step before the last one handled (a plant restarted from its quarter-end checkpoint):
        go back to the journal's state after step k-1 and forget what it recorded later. Without a journal or
        that state, go on from the current state (the transitions of the quarters replayed come twice)."""
        to = m["k"] - 1
        ck = self.journal.latest(to) if self.journal is not None and to >= 0 else None
        if self.journal is None or self.rebuild is None or (to >= 0 and (ck is None or ck.step != to)):
            log.error("aggregator: the plant went back to step %d; no journal state after step %d to go back to",
                      m["k"], to)
            return
        self.journal.truncate_after(to)
        logic = self.rebuild()
        if ck is not None:
            logic = restore_checkpoint(self.journal, logic, ck, f"{self.journal.path}: checkpoint of step {to}")
        self.logic = logic
        self.started, self._same_day = ck is not None, False
        self.stats["rewinds"] += 1
        log.warning("aggregator: the plant went back to step %d: back to the journal's state after step %d, "
                    "%d later steps forgotten", m["k"], to, self._last[0] - to)

    def _is_quarter_end(self, m: dict) -> bool:
        """Step m is the last dispatch step of its quarter (the plant's next readings end the quarter)."""
        per_q = int(round(QUARTER_S / self.logic.dispatcher.pi.dt_s))
        return m["k"] % per_q == per_q - 1

    def _rejoin_after_gap(self, m: dict, ck) -> None:
        """Steps ck.step+1 .. m.k-1 ran without this aggregator: drop the open transition if its quarter is gone."""
        self.stats["steps_missed"] += m["k"] - ck.step - 1
        log.warning("aggregator: resumed at step %d, %d steps after the journal's last", m["k"], m["k"] - ck.step - 1)
        per_q = int(round(QUARTER_S / self.logic.dispatcher.pi.dt_s))
        q_now, q_ck = m["k"] // per_q, ck.step // per_q
        closes_own = m["quarter_start"] and q_now == q_ck + 1    # this message ends the journal's open quarter
        if q_now != q_ck and not closes_own:
            self.logic.setpoint_kw = None        # the open quarter's transition cannot be closed: dropped
            if not m["quarter_start"]:
                self.started = False             # open the current quarter as a joining aggregator does
                self._same_day = m["day"] == ck.day

    def run(self) -> dict | None:
        self.declare()
        self.publish_status("waiting")
        last = time.monotonic()
        while not self.stop.is_set():
            try:
                m = self.readings_q.get(timeout=1.0)
            except queue.Empty:
                if time.monotonic() - last > self.plant_timeout_s:
                    log.error("aggregator: no readings for %.0f s, giving up", self.plant_timeout_s)
                    return None
                continue
            if m is None:
                break
            last = time.monotonic()
            if not self.step(m):
                self.publish_status("done")
                c = self.logic.controller
                return {"tuples": c.tuples.arrays() if hasattr(c, "tuples") else None,
                        "fit_log": list(getattr(c, "fit_log", [])), "day_states": list(self.logic.day_states),
                        "stats": dict(self.stats), "malformed": dict(self.malformed.counts)}
        return None

    def close(self) -> None:
        close_all(self.s, self._entities)


def _natural(name: str):
    """s2 before s10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def run_identity(a) -> dict:
    """What a journal must agree on to be resumed by this run."""
    return {"controller": a.controller, "objective": a.objective, "seed": a.seed, "days": a.days,
            "peak_policy": getattr(a, "peak_policy", None),
            "start": a.start.isoformat(), "buildings": a.buildings, "plant_dt": a.plant_dt,
            "dispatch_dt": a.dispatch_dt, "data": str(a.data) if a.data else None,
            "scenario": str(a.scenario) if a.scenario else None}


def open_journal(a, logic):
    """(journal, logic, checkpoint): a new journal, or the logic restored from the journal's last step."""
    journal = Journal(a.journal, run_identity(a), resume=a.resume)
    if not a.resume:
        return journal, logic, None
    if a.resume_at is not None:
        journal.truncate_after(a.resume_at)
    ck = journal.latest()
    if ck is None:           # died before its first step: start afresh on the same journal
        return journal, logic, None
    check_resumable(a.controller)   # ControllerResumeError: a controller whose state the journal cannot hold
    restored = restore_checkpoint(journal, logic, ck, f"{a.journal}: checkpoint of step {ck.step}")
    n = len(restored.controller.tuples) if hasattr(restored.controller, "tuples") else 0
    log.warning("aggregator: resumed from %s at step %d (day %d, quarter %d): %d transitions, policy of day %s",
                a.journal, ck.step, ck.day, ck.quarter, n,
                getattr(restored.controller, "day", None) if getattr(restored.controller, "model", None) else None)
    return journal, restored, ck


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dhn.aggregator.node", description="swarm aggregator node")
    add_run_args(ap)
    ap.add_argument("--bid-timeout", type=float, default=env_default("BID_TIMEOUT", 5.0, float),
                    help="longest wait for a live agent's bid, s")
    ap.add_argument("--plant-timeout", type=float, default=env_default("PLANT_TIMEOUT", 900.0, float))
    ap.add_argument("--journal", type=Path, default=env_default("JOURNAL", None, Path),
                    help="record every step here (SQLite, aggregator/journal.py); required by --resume")
    ap.add_argument("--resume", action="store_true", help="continue the run recorded in --journal")
    ap.add_argument("--concentrators", type=int, default=env_default("CONCENTRATORS", 0, int),
                    help="clear on the curves of this many concentrator nodes instead of every bid")
    ap.add_argument("--resume-at", type=int, default=None, metavar="STEP",
                    help="with --resume: go back to the state after dispatch step STEP (the plant's checkpoint)")
    a = ap.parse_args(argv)
    try:
        return run_node(a)
    except DhnError as e:
        return report_node_error("aggregator", e)


def run_node(a: argparse.Namespace) -> int:
    """The aggregator node of the parsed options `a` until the run ends; NodeOptionError (a DhnError) on options
    that cannot work."""
    loaded, code = setup_node(a, "aggregator")
    if loaded is None:
        return code
    inputs, scenario, start_row = loaded
    n = scenario.n_buildings
    # the controller's forecasts from the run's world, as dhn simulate's (dhn.engine.simulate.simulate_arm)
    info = resolve_information(getattr(a, "world", None), getattr(a, "forecast", None),
                               getattr(a, "sensor_noise", None), getattr(a, "gains", None), getattr(a, "stock", None))

    def build() -> AggregatorLogic:
        """A fresh logic of the run (what a journal state is restored into)."""
        controller = make_controller(a.controller, a.objective, scenario, a.seed, getattr(a, "peak_policy", None),
                                     inputs=inputs, start_row=start_row, band_c=getattr(a, "band", None))
        return AggregatorLogic(controller, inputs, start_row, scenario.chp, a.dispatch_dt,
                               max_flow_kg_s=2.0 * SUBSTATION_MAX_FLOW_KG_S * n,   # = max_flow_target_kg_s(plant)
                               forecasts=forecast_provider(info, inputs, a.seed))
    logic = build()
    journal, resumed = None, None
    if a.resume and a.journal is None:
        raise NodeOptionError("--resume needs --journal")
    if a.journal is not None:
        try:
            journal, logic, resumed = open_journal(a, logic)
        except JournalError as e:
            raise NodeOptionError(f"--journal: {e}") from None
    session, code = open_node_session("aggregator", a.connect)
    if session is None:
        return code
    node = AggregatorNode(session, Keys(a.prefix), logic, n, a.bid_timeout, a.plant_timeout, journal, resumed,
                          a.concentrators, rebuild=build if resumable(a.controller) else None)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: (node.stop.set(), node.readings_q.put(None)))
    code = 0
    try:
        result = node.run()
        if result is None:
            code = 130 if node.stop.is_set() else 1
        elif a.result is not None:
            write_record(a.result, result, AGGREGATOR_RESULT)
    finally:
        node.close()
        if journal is not None:
            journal.close()
    if node.malformed.total:
        log.warning("aggregator: dropped malformed messages %s", node.malformed.counts)
    return code


if __name__ == "__main__":
    sys.exit(main())
