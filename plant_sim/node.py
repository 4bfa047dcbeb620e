"""The swarm's plant node: steps the plant on the simulated clock and publishes its sensors.

    python -m dhn.plant_sim.node --connect tcp/127.0.0.1:7447 [run options] --result plant.npz

Lockstep (docs/PROTOCOL.md): for each dispatch step k the node publishes one readings message,
then waits until every live participant has acted on k (the aggregator's clearing for k, or the
agents' valve commands when no market runs), applies the valves and steps. Every wait on a
participant is bounded; a building left without a command is driven by the substation's own
hysteresis watchdog (agents/thermostat.py) and counted.

The plant is stepped through `dhn.clock.run_quarter`, the same schedule the in-process runner
(dhn.engine.inprocess.LocalLoop) drives, so that the swarm gives the same trajectory.
"""
from __future__ import annotations

import argparse
import datetime as dt
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dhn.agents.thermostat import Hysteresis
from dhn.bus.keys import Keys
from dhn.bus.messages import Malformed
from dhn.bus.node_cli import add_run_args
from dhn.bus.session import close_all, env_default, open_node_session
from dhn.clock import QUARTERS_PER_DAY, DispatchClock, run_quarter
from dhn.errors import DhnError
from dhn.plant_sim.checkpoint import (
    CheckpointError,
    PlantCheckpoints,
    load_object_state,
    load_plant_state,
    object_state,
    plant_state,
)
from dhn.plant_sim.gains import GainSchedule, make_gains
from dhn.plant_sim.node_args import setup_node
from dhn.plant_sim.node_bus import PlantBus
from dhn.plant_sim.plant import Plant
from dhn.plant_sim.recorder import QuarterRecorder
from dhn.plant_sim.sensors import SensorModel, make_sensor
from dhn.plant_sim.world import resolve_information
from dhn.records import write_record

log = logging.getLogger("dhn.plant")


def write_result(path: Path | None, result: dict, kind: str = "plant-result") -> None:
    """Write a node's records to `path` (None: nowhere) as a dhn.records file of `kind` (atomically)."""
    if path is None:
        return
    write_record(path, result, kind)


# ---------------------------------------------------------------------------------------------- node
class PlantNode(PlantBus):
    """The plant on the bus: join queryable, readings publisher (PlantBus, plant_sim/node_bus.py), lockstep
    gathering of valve commands, the run quarter by quarter and its checkpoints."""

    def __init__(self, session, keys: Keys, plant, days: int, dispatch_dt_s: float, market: bool,
                 start: dt.date, realtime: float = 0.0, apply: str = "award", start_timeout_s: float = 300.0,
                 agent_timeout_s: float = 5.0, aggregator_timeout_s: float = 900.0, progress: bool = False,
                 aggregator_grace_s: float = 0.0, concentrators: int = 0):
        self.s = session
        self.keys = keys
        self.plant = plant
        self.days = days
        self.dispatch_dt_s = float(dispatch_dt_s)
        self.market = market
        self.start = dt.datetime.combine(start, dt.time())
        self.realtime = realtime
        self.apply = apply
        self.start_timeout_s = start_timeout_s
        self.agent_timeout_s = agent_timeout_s
        self.aggregator_timeout_s = aggregator_timeout_s
        self.aggregator_grace_s = aggregator_grace_s   # hold the clock this long for a vanished aggregator
        self.concentrators = concentrators            # > 0: the award comes from this many concentrators
        self.awards: dict[int, dict[str, tuple[list[int], str]]] = {}
        self.conc_alive: set[str] = set()
        self._conc_ids: dict[tuple[str, str], list[int]] = {}
        self._readings_k: bytes | None = None           # the readings message of the current step (re-sent)
        self.checkpoints = None                          # plant_sim.checkpoint.PlantCheckpoints, one per quarter
        self.resume_state: dict | None = None            # a checkpoint to continue from
        self.before_readings = False      # resumed, no readings sent yet: what comes is the dead node's (ignored)
        self.progress = progress
        self.n = plant.b.n
        self.malformed = Malformed("plant")
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.watchdog = Hysteresis(plant.measured_air_c())
        self.valve_state = self.watchdog.valve_open.copy()
        # bus state (guarded by cond)
        self.assigned: dict[int, tuple[str, float]] = {}
        self.alive: set[int] = set()
        self.aggregator_alive = False
        self.agg_at_publish = False
        self.alive_at_publish: set[int] = set()      # agents live when the current step's readings went out
        self.cleared_k = -1                           # last step stepped on a market clearing
        self.cleared_priority: float | None = None
        self.valve_cmds: dict[int, dict[int, tuple[bool, str]]] = {}
        self.clearings: dict[int, dict] = {}
        self.setpoints: dict[int, dict] = {}
        self.valve_count: dict[int, int] = {}         # valve commands received per step
        self.applied: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # (valves, awarded) of recent steps
        self._want = None                             # predicate the main thread waits for
        self.k = 0
        self.state = "waiting"
        self.stats = {"watchdog_valves": 0, "missing_valves": 0, "valve_mismatch": 0, "aggregator_waits_timed_out": 0,
                      "aggregator_outages": 0, "readings_resent": 0, "missing_awards": 0,
                      "steps_without_clearing": 0, "joins": 0, "valve_commands": 0,
                      "first_step_without_clearing": -1, "last_step_without_clearing": -1}
        self.cycle_s: list[float] = []
        self.step_s: list[float] = []
        self.wait_s: list[float] = []       # readings published -> valves in hand
        self.wake_s: list[float] = []       # clearing received (callback) -> main thread running on it
        self._t_clearing = 0.0
        # set for the run by run() (and declare()): None or empty until then
        self.pub_readings = self.pub_status = None
        self.dispatch_per_q = 0                       # dispatch steps per quarter-hour
        self.n_steps = 0                              # dispatch steps of the whole run
        self.rec = None                               # plant_sim.recorder.QuarterRecorder of the run
        self.violation_kh = 0.0
        self.priority = 0.0                           # the last cleared priority p*
        self.quarter_end: dict | None = None          # the last quarter's record (the aggregator's quarter_end)
        self._pending_quarter_end: dict | None = None  # the record the next readings carry to the aggregator
        self._entities = []

    # ------------------------------------------------------------------ lockstep
    def wait_start(self) -> bool:
        """Wait until every building has a live agent and the aggregator is up (bounded)."""
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline and not self.stop.is_set():
            self.publish_status("waiting")
            if self.wait_for(lambda: len(self.alive) >= self.n and self.aggregator_alive
                             and len(self.conc_alive) >= self.concentrators, 0.5):
                return True
        with self.cond:
            log.warning("plant: starting with %d of %d agents, aggregator %s", len(self.alive), self.n,
                        "up" if self.aggregator_alive else "absent")
        return False

    def _agg_up(self) -> bool:
        return self.aggregator_alive and self.agg_at_publish

    def wait_aggregator(self, got) -> bool:
        """Wait (bounded) until got() holds: a message of the current step from the aggregator.

        If the aggregator vanishes meanwhile and aggregator_grace_s > 0 (a supervisor restarts it from its
        journal), hold the simulated clock up to that long for it to come back, then send the step's readings
        again so the newcomer can act on this very step. Otherwise go on without it (the agents fail over)."""
        ok = self.wait_for(lambda: got() or not self._agg_up(), self.aggregator_timeout_s)
        if got() or self.aggregator_grace_s <= 0 or ok is False:
            return ok
        self.stats["aggregator_outages"] += 1
        log.warning("plant: holding step %d up to %.0f s for the aggregator to come back", self.k,
                    self.aggregator_grace_s)
        if not self.wait_for(lambda: got() or self.aggregator_alive, self.aggregator_grace_s):
            log.warning("plant: no aggregator after %.0f s, going on without it", self.aggregator_grace_s)
            return False
        if not got():
            with self.cond:
                self.agg_at_publish = True
            self.pub_readings.put(self._readings_k)
            self.stats["readings_resent"] += 1
        return self.wait_for(lambda: got() or not self._agg_up(), self.aggregator_timeout_s)

    def wait_setpoint(self, k: int) -> float | None:
        ok = self.wait_aggregator(lambda: k in self.setpoints)
        with self.cond:
            m = self.setpoints.pop(k, None)
            for old in [j for j in self.setpoints if j < k]:
                del self.setpoints[old]
        if m is None:
            if not ok:
                self.stats["aggregator_waits_timed_out"] += 1
            return None
        return m["setpoint_kw"]

    def gather_valves(self, k: int, watchdog: np.ndarray) -> np.ndarray:
        """The valves of step k: the market's award (or the agents' commands), else the watchdog's."""
        n = self.n
        valves = np.zeros(n, dtype=bool)
        have = np.zeros(n, dtype=bool)
        clearing = None
        if self.market:
            ok = self.wait_aggregator(lambda: k in self.clearings)
            if not ok and self._agg_up():
                self.stats["aggregator_waits_timed_out"] += 1
            with self.cond:
                clearing = self.clearings.pop(k, None)
                if clearing is not None:
                    self.wake_s.append(time.perf_counter() - self._t_clearing)
                if clearing is None:
                    self.stats["steps_without_clearing"] += 1
                    if self.stats["first_step_without_clearing"] < 0:
                        self.stats["first_step_without_clearing"] = k
                    self.stats["last_step_without_clearing"] = k
                else:
                    self.priority = clearing["priority"]
                    self.cleared_k, self.cleared_priority = k, clearing["priority"]
                cmds = dict(self.valve_cmds.get(k, {}))
            # an agent on its local thermostat overrides the market; otherwise the award is the command
            for i, (op, mode) in cmds.items():
                if mode == "thermostat" or self.apply == "agent":
                    valves[i] = op
                    have[i] = True
            if clearing is not None and self.concentrators:
                award = self.concentrator_award(k, n)
            elif clearing is not None:
                award = clearing["award"]
            if clearing is not None:
                for i in range(n):
                    a = award[i]
                    if not have[i] and a != "-" and not (self.apply == "agent" and i in self.alive):
                        valves[i] = a == "1"
                        have[i] = True
        # whoever is still missing: wait (bounded) for the live agents' own commands
        missing = [i for i in range(n) if not have[i]]
        if missing:
            # an agent that came up after readings k went out (a newcomer joining) never saw them: not waited for
            def got_all():
                c = self.valve_cmds.get(k, {})
                return all(i in c for i in missing if i in self.alive and i in self.alive_at_publish)
            self.wait_for(got_all, self.agent_timeout_s)
            with self.cond:
                c = self.valve_cmds.get(k, {})
                for i in missing:
                    if i in c:
                        valves[i] = c[i][0]
                        have[i] = True
                    else:
                        valves[i] = watchdog[i]
                        self.stats["watchdog_valves"] += 1
                        if i in self.alive and i in self.alive_at_publish:
                            self.stats["missing_valves"] += 1
        with self.cond:
            if clearing is not None and self.apply == "award":
                # a market command can only contradict an award: a building left out of the clearing ('-', e.g.
                # a late bid after a reconnection) ran on its own command or the watchdog
                awarded = np.fromiter((a != "-" for a in award), dtype=bool, count=n)
                self.applied[k] = (valves.copy(), awarded)
                for i, (op, mode) in self.valve_cmds.get(k, {}).items():
                    if mode == "market" and awarded[i] and op != bool(valves[i]):
                        self.stats["valve_mismatch"] += 1
            for old in [j for j in self.applied if j < k - 4]:
                del self.applied[old]
            for old in [j for j in self.valve_count if j < k - 4]:
                del self.valve_count[old]
            self.valve_cmds.pop(k, None)
            for old in [j for j in self.valve_cmds if j <= k]:
                del self.valve_cmds[old]
            for old in [j for j in self.clearings if j <= k]:
                del self.clearings[old]
            self.k = k + 1
        return valves

    def run(self) -> dict:
        """The whole run, quarter by quarter through dhn.clock.run_quarter; returns this node's records."""
        clock = DispatchClock.of(self.plant.dt_s, self.dispatch_dt_s)
        ppd = clock.plant_per_dispatch
        self.dispatch_per_q = clock.dispatch_per_quarter
        self.n_steps = self.days * QUARTERS_PER_DAY * self.dispatch_per_q
        self.rec = QuarterRecorder(self.days, self.n)
        self.violation_kh = 0.0
        self.priority = 0.0
        self.quarter_end = None
        q_start, wall_before = 0, 0.0
        if self.resume_state is not None:
            q_start, wall_before = self._restore(self.resume_state)
            self.before_readings = True
            log.warning("plant: resumed from %s at step %d (quarter %d)", self.checkpoints.path, self.k, q_start)
        p, rec = self.plant, self.rec
        self._pending_quarter_end = self.quarter_end
        self.declare()
        t_join = time.monotonic()
        all_joined = self.wait_start()
        startup_s = time.monotonic() - t_join
        self.publish_status("running")
        t0 = time.monotonic() - wall_before
        t_k0 = time.monotonic() - self.k * self.dispatch_dt_s / self.realtime if self.realtime > 0 else 0.0
        timing = {"prev": None, "ts": 0.0, "sp": None}

        def dispatch(i: int) -> np.ndarray:
            """Dispatch instant i of the quarter: readings out, then the setpoint (i = 0) and the valves in."""
            k = self.k
            if self.realtime > 0:
                delay = t_k0 + k * self.dispatch_dt_s / self.realtime - time.monotonic()
                if delay > 0:
                    self.stop.wait(delay)
            now = time.perf_counter()
            if timing["prev"] is not None:
                self.cycle_s.append(now - timing["prev"])
            timing["prev"] = now
            with self.cond:   # an aggregator that comes up during step k joins at k+1
                self.agg_at_publish = self.aggregator_alive
                self.before_readings = False
            self._readings_k = self.readings_msg(self._pending_quarter_end, False)
            self.pub_readings.put(self._readings_k)
            self._pending_quarter_end = None
            wd = self.watchdog.update(p.measured_air_c())
            if i == 0:
                timing["sp"] = self.wait_setpoint(k)
            valves = self.gather_valves(k, wd)
            self.valve_state = valves
            timing["ts"] = time.perf_counter()
            self.wait_s.append(timing["ts"] - now)
            return valves

        def after_step(s: int) -> None:
            if s % ppd == ppd - 1 or s == clock.plant_per_quarter - 1:
                self.step_s.append(time.perf_counter() - timing["ts"])
            if self.stop.is_set():
                raise KeyboardInterrupt

        for gq in range(q_start, self.days * QUARTERS_PER_DAY):
            d, q = divmod(gq, QUARTERS_PER_DAY)
            timing["sp"] = None
            run_quarter(p, rec, clock, dispatch, after_step)
            sp = timing["sp"]
            viol = rec._viol
            p_mean = rec.end_quarter(p, sp, self.priority if self.market else None)
            self.violation_kh += viol
            quarter_end = {"q": d * QUARTERS_PER_DAY + q, "day": d, "quarter": q, "mean_kw": float(p_mean),
                           "day_peak_kw": rec.day_peak_kw(d) if q == QUARTERS_PER_DAY - 1 else None}
            self._pending_quarter_end = quarter_end
            if self.checkpoints is not None:
                self.quarter_end = quarter_end
                self.checkpoints.save(self.k - 1, gq, self._state(gq + 1, time.monotonic() - t0))
            if self.progress and q % 8 == 7:
                print(f"plant: day {d + 1}/{self.days} quarter {q + 1}/96 "
                      f"({time.monotonic() - t0:.1f} s wall)", file=sys.stderr, flush=True)
        self.pub_readings.put(self.readings_msg(self._pending_quarter_end, True))
        wall = time.monotonic() - t0
        if self.market and self.apply == "award":   # check the last step's commands too
            last = self.k - 1
            self.wait_for(lambda: self.valve_count.get(last, 0) >= len(self.alive), self.agent_timeout_s)
        self.publish_status("done")
        return {"series": rec.series, "air_c": rec.air_c, "meters": dict(p.meters.__dict__),
                "balance_rel_error": p.energy_balance_rel_error(), "sim_steps": p.step_index, "wall_time_s": wall,
                "startup_s": startup_s, "all_joined": all_joined, "stats": dict(self.stats),
                "malformed": dict(self.malformed.counts), "cycle_s": np.array(self.cycle_s),
                "step_s": np.array(self.step_s), "wait_s": np.array(self.wait_s), "wake_s": np.array(self.wake_s),
                "dispatch_per_q": self.dispatch_per_q}

    # ------------------------------------------------------------------ checkpoints
    STATE = ("rec", "violation_kh", "priority", "quarter_end", "watchdog", "valve_state", "stats", "cleared_k",
             "cleared_priority", "k", "cycle_s", "step_s", "wait_s", "wake_s")

    def _state(self, next_quarter: int, wall_s: float) -> dict:
        """This node's state at a quarter end as plain values and arrays (plant_sim/checkpoint.py)."""
        st = {name: getattr(self, name) for name in self.STATE}
        st.update(rec=self.rec.to_state(), watchdog=object_state(self.watchdog), plant=plant_state(self.plant),
                  next_quarter=next_quarter, wall_s=wall_s)
        return st

    def _restore(self, st: dict) -> tuple[int, float]:
        """Put `_state` output back into this node, its recorder, watchdog and (freshly built) plant."""
        for name in self.STATE:
            if name not in ("rec", "watchdog"):
                setattr(self, name, st[name])
        self.rec.load_state(st["rec"])
        load_object_state(self.watchdog, st["watchdog"])
        load_plant_state(self.plant, st["plant"])
        return st["next_quarter"], st["wall_s"]

    def close(self) -> None:
        close_all(self.s, self._entities)


def sensor_and_gains(a, n_buildings: int) -> tuple[SensorModel | None, GainSchedule]:
    """The plant's sensors and internal gains from the run options, resolved as `dhn simulate` resolves them
    (dhn.plant_sim.world): options the node was not given (--world, --sensor-noise, --gains) are the ideal world's."""
    info = resolve_information(getattr(a, "world", None), None, getattr(a, "sensor_noise", None),
                               getattr(a, "gains", None))
    return make_sensor(info.sensor_noise_k, a.seed), make_gains(info.gains, n_buildings, a.seed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dhn.plant_sim.node", description="swarm plant node")
    add_run_args(ap)
    ap.add_argument("--realtime", type=float, default=env_default("REALTIME", 0.0, float),
                    help="simulated seconds per wall second (0: as fast as the slowest participant)")
    ap.add_argument("--apply", choices=("award", "agent"), default=env_default("APPLY", "award"),
                    help="award: step on the clearing's award (the agents' valve rule); "
                         "agent: also wait for every agent's valve command")
    ap.add_argument("--start-timeout", type=float, default=env_default("START_TIMEOUT", 300.0, float))
    ap.add_argument("--agent-timeout", type=float, default=env_default("AGENT_TIMEOUT", 5.0, float))
    ap.add_argument("--aggregator-timeout", type=float, default=env_default("AGGREGATOR_TIMEOUT", 900.0, float))
    ap.add_argument("--aggregator-grace", type=float, default=env_default("AGGREGATOR_GRACE", 0.0, float),
                    help="hold the clock this many s for an aggregator that vanished (0: go on at once)")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--concentrators", type=int, default=env_default("CONCENTRATORS", 0, int),
                    help="take the award from this many concentrator nodes (hierarchical aggregation)")
    ap.add_argument("--checkpoint", type=Path, default=env_default("CHECKPOINT", None, Path),
                    help="save the plant's state here at every quarter end (SQLite, plant_sim/checkpoint.py)")
    ap.add_argument("--resume", action="store_true", help="continue from the newest state in --checkpoint")
    ap.add_argument("--no-market", action="store_true",
                    help="the controller runs no market: the agents follow their thermostats (so does "
                         "--controller default; a user's controller says so with uses_market = False)")
    a = ap.parse_args(argv)
    loaded, code = setup_node(a, "plant")
    if loaded is None:
        return code
    inputs, scenario, start_row = loaded
    try:
        sensor, gains = sensor_and_gains(a, scenario.n_buildings)
    except DhnError as e:
        print(f"plant: error: {e}", file=sys.stderr)
        return 2
    plant = Plant(scenario, inputs, start_row, seed=a.seed, dt_s=a.plant_dt, sensor=sensor, gains=gains)
    if getattr(a, "band", None):
        plant.band_c = tuple(a.band)      # the recorder's comfort figures and the join replies' band
    session, code = open_node_session("plant", a.connect)
    if session is None:
        return code
    market = a.controller != "default" and not a.no_market
    node = PlantNode(session, Keys(a.prefix), plant, a.days, a.dispatch_dt, market, a.start,
                     realtime=a.realtime, apply=a.apply, start_timeout_s=a.start_timeout,
                     agent_timeout_s=a.agent_timeout, aggregator_timeout_s=a.aggregator_timeout, progress=a.progress,
                     aggregator_grace_s=a.aggregator_grace, concentrators=a.concentrators)
    if a.resume and a.checkpoint is None:
        print("plant: error: --resume needs --checkpoint", file=sys.stderr)
        return 2
    if a.checkpoint is not None:
        try:
            node.checkpoints = PlantCheckpoints(a.checkpoint, resume=a.resume)
            latest = node.checkpoints.latest(plant) if a.resume else None
        except CheckpointError as e:
            print(f"plant: error: --checkpoint: {e}", file=sys.stderr)
            return 2
        if latest is not None:
            node.resume_state = latest[2]
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: node.stop.set())
    code = 0
    try:
        result = node.run()
        write_result(a.result, result)
    except KeyboardInterrupt:
        code = 130
        try:
            node.publish_status("stopped")
        except Exception:
            pass
    finally:
        node.close()
    if node.malformed.total:
        log.warning("plant: dropped malformed messages %s", node.malformed.counts)
    return code


if __name__ == "__main__":
    sys.exit(main())
