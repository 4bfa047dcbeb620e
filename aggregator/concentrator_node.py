"""A concentrator node: one per street or feeder, between its agents and the aggregator.

    python -m dhn.aggregator.concentrator_node --connect tcp/127.0.0.1:7447 --name s0 --buildings 0-249

Per dispatch step k it collects the bids of its buildings' live agents (`<prefix>/tcl/<id>/bid`,
waiting at most --bid-timeout for each live one), sums them into one bid curve in building order
(aggregator/concentrator.py: the sum is exact, so clearing the sums gives the flat clearing's
priority) and publishes it as a `curve` on `<prefix>/concentrator/<name>/curve`. It forwards the
aggregator's clearing down to its agents on `<prefix>/concentrator/<name>/clearing` (the same
bytes), so in a multi-host swarm the agents only listen to their local concentrator.

Light like the agents (zenoh, msgpack, numpy): it runs on the agents' host.
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from dhn.agents.tcl import valve_open
from dhn.aggregator.concentrator import concentrate_steps
from dhn.bus import session as bus
from dhn.bus.keys import DEFAULT_PREFIX, Keys
from dhn.bus.messages import BusError, Malformed, decode, encode, safe_callback
from dhn.bus.node_cli import setup_logging
from dhn.bus.security import format_ids, parse_ids
from dhn.errors import DhnError

log = logging.getLogger("dhn.concentrator")


@dataclass(frozen=True)
class StepCurve:
    """One step's summed bid curve of a concentrator's buildings and how many bids went into it."""
    breaks: tuple[float, ...]
    levels: tuple[float, ...]
    market_bids: int
    thermostat_bids: int


class StepBids:
    """The bids of one concentrator's buildings for the steps in flight (pure bookkeeping, no I/O)."""

    def __init__(self, ids: list[int]):
        self.ids = list(ids)
        self.index = {i: j for j, i in enumerate(self.ids)}
        self.steps: dict[int, dict[int, tuple[str, float, float]]] = {}
        self.cleared_bids: dict[int, tuple[list[int], np.ndarray, np.ndarray]] = {}

    def add(self, k: int, i: int, entry: tuple[str, float, float]) -> None:
        self.steps.setdefault(k, {})[i] = entry

    def complete(self, k: int, alive: set[int]) -> bool:
        got = self.steps.get(k, {})
        return all(i in got for i in alive)

    def curve(self, k: int) -> StepCurve:
        """The curve of step k, the bids summed in building order; the market bids are kept for the award of
        step k."""
        got = self.steps.pop(k, {})
        for old in [j for j in self.steps if j < k]:
            del self.steps[old]
        market = [i for i in self.ids if i in got and got[i][0] == "market"]
        corner = np.array([got[i][1] for i in market], dtype=float)
        flow = np.array([got[i][2] for i in market], dtype=float)
        self.cleared_bids[k] = (market, corner, flow)
        for old in [j for j in self.cleared_bids if j < k - 4]:
            del self.cleared_bids[old]
        c = concentrate_steps(corner, flow)
        return StepCurve(c.breaks, c.levels, len(market), sum(1 for i in got if got[i][0] != "market"))

    def award(self, k: int, priority: float) -> str | None:
        """Per building of this concentrator, in id order: '1' its bid of step k is positive at the cleared
        priority (the agents' own valve rule, agents/tcl.valve_open), '0' not, '-' no market bid; None if
        step k's bids are not (or no longer) known."""
        got = self.cleared_bids.pop(k, None)
        if got is None:
            return None
        market, corner, flow = got
        out = ["-"] * len(self.ids)
        for i, o in zip(market, valve_open(corner, flow, priority).tolist()):
            out[self.index[i]] = "1" if o else "0"
        return "".join(out)


class ConcentratorNode:
    def __init__(self, session, keys: Keys, name: str, ids: list[int], bid_timeout_s: float = 5.0):
        self.s = session
        self.keys = keys
        self.name = name
        self.ids = ids
        self.idset = set(ids)
        self.bid_timeout_s = bid_timeout_s
        self.book = StepBids(ids)
        self.alive: set[int] = set()
        self.malformed = Malformed(f"concentrator {name}")
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.sent_k = -1
        self.first_bid_at: dict[int, float] = {}
        self.stats = {"curves": 0, "missed_bids": 0, "clearings_forwarded": 0, "late_bids": 0, "awards": 0}
        self.spec = format_ids(ids)
        self.pub_curve = self.pub_down = self.pub_award = None   # declared by declare()
        self._entities = []

    def declare(self) -> None:
        import zenoh
        k, s = self.keys, self.s
        block = zenoh.CongestionControl.BLOCK
        self.pub_curve = s.declare_publisher(k.concentrator_curve(self.name), congestion_control=block)
        self.pub_down = s.declare_publisher(k.concentrator_clearing(self.name), congestion_control=block)
        self.pub_award = s.declare_publisher(k.concentrator_award(self.name), congestion_control=block)
        lv = s.liveliness()
        self._entities.append(lv.declare_subscriber(k.alive_tcls, safe_callback(self.on_alive, self.malformed,
                                                                                "liveliness"), history=True))
        for i in self.ids:    # one subscription per building: the router routes only these bids here
            self._entities.append(s.declare_subscriber(k.bid(i), safe_callback(self.on_bid, self.malformed, "bid")))
        self._entities.append(s.declare_subscriber(k.clearing, safe_callback(self.on_clearing, self.malformed,
                                                                             "clearing")))
        self._entities.append(s.declare_subscriber(k.readings, safe_callback(self.on_readings, self.malformed,
                                                                             "readings")))
        self._entities.append(s.declare_subscriber(k.plant_status, safe_callback(self.on_status, self.malformed,
                                                                                 "plant_status")))
        self._entities.append(lv.declare_token(k.alive_concentrator(self.name)))

    # ------------------------------------------------------------------ callbacks
    def on_bid(self, sample) -> None:
        """A bid of one of this concentrator's buildings for step k."""
        m = decode(sample.payload, "bid")
        i, k = m["id"], m["k"]
        if i not in self.idset or self.keys.building_of(sample.key_expr) != i:
            raise BusError(f"bid: id {i} is not a building of concentrator {self.name} (key {sample.key_expr})")
        if m["mode"] == "market" and (len(m["breaks"]) != 1 or m["levels"][1] != 0.0):
            raise BusError("bid: single-step TCL bids only (one break, levels [L_d, 0])")
        entry = (m["mode"], m["breaks"][0], m["levels"][0]) if m["mode"] == "market" else (m["mode"], 0.0, 0.0)
        with self.cond:
            if k <= self.sent_k:
                self.stats["late_bids"] += 1
                return
            self.book.add(k, i, entry)
            self.first_bid_at.setdefault(k, time.monotonic())
            self.cond.notify_all()

    def on_readings(self, sample) -> None:
        """Step k has begun: its clock starts even if none of this street's agents is alive to bid."""
        m = decode(sample.payload, "readings")
        if m["final"] or not m["market"]:
            return
        with self.cond:
            k = m["k"]
            if k > self.sent_k:
                self.book.steps.setdefault(k, {})
                self.first_bid_at.setdefault(k, time.monotonic())
                self.cond.notify_all()

    def on_alive(self, sample) -> None:
        i = self.keys.building_of(sample.key_expr)
        if i not in self.idset:
            return
        with self.cond:
            (self.alive.add if bus.is_put(sample) else self.alive.discard)(i)
            self.cond.notify_all()

    def on_clearing(self, sample) -> None:
        """Forward the clearing to this street's agents, and send the plant this street's award."""
        m = decode(sample.payload, "clearing")      # validated before it goes down
        self.pub_down.put(bytes(sample.payload))
        self.stats["clearings_forwarded"] += 1
        with self.cond:
            aw = self.book.award(m["k"], m["priority"])
        if aw is not None:
            self.pub_award.put(encode("award", m["t"], k=m["k"], name=self.name, buildings=self.spec, award=aw))
            self.stats["awards"] += 1

    def on_status(self, sample) -> None:
        m = decode(sample.payload, "plant_status")
        if m["state"] in ("done", "stopped"):
            self.stop.set()
            with self.cond:
                self.cond.notify_all()

    # ------------------------------------------------------------------ main loop
    def _ready(self) -> int | None:
        """The oldest step in flight that is complete or timed out (None: none yet)."""
        if not self.book.steps:
            return None
        k = min(self.book.steps)
        now = time.monotonic()
        if self.book.complete(k, self.alive) or now - self.first_bid_at.get(k, now) >= self.bid_timeout_s:
            return k
        return None

    def run(self) -> None:
        self.declare()
        while not self.stop.is_set():
            with self.cond:
                self.cond.wait_for(lambda: self._ready() is not None or self.stop.is_set(), 0.2)
                k = self._ready()
                if k is None:
                    continue
                missing = sum(1 for i in self.alive if i not in self.book.steps.get(k, {}))
                curve = self.book.curve(k)
                self.first_bid_at.pop(k, None)
                self.sent_k = k
            if missing:
                self.stats["missed_bids"] += missing
                log.warning("concentrator %s: step %d without %d bid(s)", self.name, k, missing)
            self.pub_curve.put(encode("curve", 0.0, k=k, name=self.name, breaks=list(curve.breaks),
                                      levels=list(curve.levels), bids=curve.market_bids,
                                      thermostat=curve.thermostat_bids, missing=missing, buildings=len(self.ids)))
            self.stats["curves"] += 1

    def close(self) -> None:
        bus.close_all(self.s, self._entities)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dhn.aggregator.concentrator_node", description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default=bus.env_default("ROUTER", bus.DEFAULT_ENDPOINT), help="zenoh router endpoint")
    ap.add_argument("--prefix", default=bus.env_default("PREFIX", DEFAULT_PREFIX))
    ap.add_argument("--name", required=True, help="this concentrator's name (a key chunk, e.g. s0)")
    ap.add_argument("--buildings", required=True, help="its building ids, e.g. 0-249 or 0-9,20-29")
    ap.add_argument("--bid-timeout", type=float, default=bus.env_default("BID_TIMEOUT", 5.0, float))
    ap.add_argument("--run-id", default="", help="tag of the swarm run that started this process")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    try:
        return run_node(a)
    except DhnError as e:
        return bus.report_node_error("concentrator", e)


def run_node(a: argparse.Namespace) -> int:
    """The concentrator node of the parsed options `a` until the run ends; NodeOptionError on bad options."""
    setup_logging(a.verbose, logging.WARNING)
    try:
        ids = sorted(parse_ids(a.buildings))
        keys = Keys(a.prefix)
        keys.concentrator_curve(a.name)
    except ValueError as e:
        raise bus.NodeOptionError(f"--buildings/--name: {e}") from None
    session, code = bus.open_node_session("concentrator", a.connect)
    if session is None:
        return code
    node = ConcentratorNode(session, keys, a.name, ids, a.bid_timeout)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: (node.stop.set()))
    try:
        node.run()
    finally:
        node.close()
        if node.malformed.total:
            log.warning("concentrator %s: dropped malformed messages %s", a.name, node.malformed.counts)
    log.info("concentrator %s: %s", a.name, node.stats)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
