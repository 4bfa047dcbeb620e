"""The swarm plant node's bus side: what it declares, the callbacks that fill its lockstep state, what it publishes.

PlantBus is the bus half of dhn.plant_sim.node.PlantNode, which sets up the state these methods share
(in PlantNode.__init__) and drives the lockstep. Every callback runs on a zenoh thread and touches that
state only under `cond`; `wait_for` is how the main thread waits for it.
"""
from __future__ import annotations

import datetime as dt
import logging
import time

import numpy as np

from dhn.bus.messages import MAX_STEP, BusError, decode, encode, safe_callback
from dhn.bus.security import parse_ids
from dhn.bus.session import is_put
from dhn.clock import QUARTERS_PER_DAY
from dhn.plant_sim.recorder import band_of

log = logging.getLogger("dhn.plant")


class PlantBus:
    """The plant node's declarations, subscriber and queryable callbacks, and its published messages."""

    # ------------------------------------------------------------------ bus
    def declare(self) -> None:
        k, s = self.keys, self.s
        import zenoh
        self.pub_readings = s.declare_publisher(k.readings, congestion_control=zenoh.CongestionControl.BLOCK)
        self.pub_status = s.declare_publisher(k.plant_status)
        lv = s.liveliness()
        self._entities.append(s.declare_queryable(k.join, self.on_join))
        self._entities.append(s.declare_subscriber(k.valves, safe_callback(self.on_valve, self.malformed, "valve")))
        self._entities.append(s.declare_subscriber(k.clearing, safe_callback(self.on_clearing, self.malformed,
                                                                             "clearing")))
        self._entities.append(s.declare_subscriber(k.setpoint, safe_callback(self.on_setpoint, self.malformed,
                                                                             "setpoint")))
        self._entities.append(lv.declare_subscriber(k.alive_tcls, safe_callback(self.on_alive_tcl, self.malformed,
                                                                                "liveliness"), history=True))
        self._entities.append(lv.declare_subscriber(k.alive_aggregator, safe_callback(
            self.on_alive_aggregator, self.malformed, "liveliness"), history=True))
        if self.concentrators:
            self._entities.append(s.declare_subscriber(k.concentrator_awards, safe_callback(
                self.on_award, self.malformed, "award")))
            self._entities.append(lv.declare_subscriber(k.alive_concentrators, safe_callback(
                self.on_alive_concentrator, self.malformed, "liveliness"), history=True))
        self._entities.append(lv.declare_token(k.alive_plant))   # last: once seen, everything above is routed

    def _wake(self) -> None:
        if self._want is not None and self._want():
            self.cond.notify_all()

    def wait_for(self, pred, timeout_s: float) -> bool:
        """Block the main thread until `pred()` (evaluated under the lock) or timeout; True if it holds."""
        with self.cond:
            self._want = pred
            try:
                return self.cond.wait_for(lambda: pred() or self.stop.is_set(), timeout_s) and pred()
            finally:
                self._want = None

    def on_join(self, query) -> None:
        try:
            m = decode(query.payload, "join", n=self.n) if query.payload is not None else None
            if m is None:
                raise BusError("join: empty query")
        except BusError as e:
            self.malformed.drop("join", e)
            try:
                query.reply(self.keys.join, encode("join_reply", self.t, buildings=[], n=self.n,
                                                   dispatch_dt_s=self.dispatch_dt_s, plant_dt_s=self.plant.dt_s,
                                                   k=self.k, reason=str(e)))
            except Exception:
                pass
            return
        now = time.monotonic()
        want = m["want"]
        with self.cond:
            if want is not None:
                # exactly the wanted ids no live agent holds; another client's pending claim does not block a
                # want (with access control only the holder of a building's credentials can declare its token)
                give = [i for i in dict.fromkeys(want) if 0 <= i < self.n and i not in self.alive]
                reason = "the wanted buildings do not exist or are held by live agents"
            else:
                free = [i for i in range(self.n)
                        if i not in self.alive and (i not in self.assigned or now - self.assigned[i][1] > 30.0)]
                give = free[:max(0, m["count"])]
                reason = "no free building"
            for i in give:
                self.assigned[i] = (m["client"], now)
            self.stats["joins"] += len(give)
            p = self.plant
            air = p.measured_air_c()
            bs = [{"id": i, "design_heat_kw": float(p.b.design_heat_kw[i]),
                   "nominal_supply_c": float(p.scenario.chp.supply_temp_c), "air_c": float(air[i]),
                   "comfort_min_c": band_of(p)[0], "comfort_max_c": band_of(p)[1],
                   "valve_open": bool(self.valve_state[i])} for i in give]
        query.reply(self.keys.join, encode("join_reply", self.t, buildings=bs, n=self.n,
                                           dispatch_dt_s=self.dispatch_dt_s, plant_dt_s=float(p.dt_s), k=self.k,
                                           reason=None if bs else reason))

    def on_valve(self, sample) -> None:
        m = decode(sample.payload, "valve", n=self.n)     # id < n
        i, k = m["id"], m["k"]
        if self.keys.building_of(sample.key_expr, self.n) != i:
            raise BusError(f"valve: id {i} does not match key {sample.key_expr}")
        if k > getattr(self, "n_steps", MAX_STEP):
            raise BusError(f"valve: step {k} is after the run's last step")
        with self.cond:
            self.stats["valve_commands"] += 1
            self.valve_count[k] = self.valve_count.get(k, 0) + 1
            applied = self.applied.get(k)
            if applied is not None:
                valves, awarded = applied
                if m["mode"] == "market" and awarded[i] and bool(valves[i]) != m["open"]:
                    self.stats["valve_mismatch"] += 1
                return
            if k < self.k or self.before_readings:
                return
            self.valve_cmds.setdefault(k, {})[i] = (m["open"], m["mode"])
            self._wake()

    def on_clearing(self, sample) -> None:
        m = decode(sample.payload, "clearing", n=self.n)  # one award entry per building
        if m["k"] > getattr(self, "n_steps", MAX_STEP):
            raise BusError(f"clearing: step {m['k']} is after the run's last step")
        with self.cond:
            # clearing k answers readings k, so it comes while the node is on step k; any other step's (one a
            # restarted node never sent, or sent again before the restart) is stale
            if m["k"] == self.k and not self.before_readings:
                self.clearings[m["k"]] = m
                self._t_clearing = time.perf_counter()
                self._wake()

    # ------------------------------------------------------------------ hierarchical aggregation
    def on_award(self, sample) -> None:
        """A concentrator's award for its buildings (its agents' valve rule at the cleared priority)."""
        m = decode(sample.payload, "award")
        name = self.keys.concentrator_of(sample.key_expr)
        if m["name"] != name:
            raise BusError(f"award: name {m['name']!r} does not match key {sample.key_expr}")
        ids = self._conc_ids.get((name, m["buildings"]))
        if ids is None:
            try:
                ids = parse_ids(m["buildings"])
            except ValueError as e:
                raise BusError(f"award: buildings {m['buildings']!r}: {e}") from None
            if ids[-1] >= self.n or len(ids) != len(m["award"]):
                raise BusError(f"award: {len(m['award'])} entries for buildings {m['buildings']!r} of a plant of "
                               f"{self.n}")
            self._conc_ids[(name, m["buildings"])] = ids
        with self.cond:
            if m["k"] >= self.k:
                self.awards.setdefault(m["k"], {})[name] = (ids, m["award"])
                self._wake()

    def on_alive_concentrator(self, sample) -> None:
        name = self.keys.concentrator_of(sample.key_expr)
        with self.cond:
            (self.conc_alive.add if is_put(sample) else self.conc_alive.discard)(name)
            self.cond.notify_all()

    def concentrator_award(self, k: int, n: int) -> str:
        """Step k's award assembled from the live concentrators' (bounded wait); '-' where none came."""
        self.wait_for(lambda: all(c in self.awards.get(k, {}) for c in self.conc_alive), self.agent_timeout_s)
        award = ["-"] * n
        with self.cond:
            got = self.awards.pop(k, {})
            for old in [j for j in self.awards if j < k]:
                del self.awards[old]
            absent = [c for c in self.conc_alive if c not in got]
        if absent:
            self.stats["missing_awards"] += len(absent)
        for ids, aw in got.values():
            for i, a in zip(ids, aw):
                award[i] = a
        return "".join(award)

    def on_setpoint(self, sample) -> None:
        m = decode(sample.payload, "setpoint")
        if m["k"] > getattr(self, "n_steps", MAX_STEP):
            raise BusError(f"setpoint: step {m['k']} is after the run's last step")
        with self.cond:
            if m["k"] == self.k and not self.before_readings:    # as a clearing: only the current step's
                self.setpoints[m["k"]] = m
                self._wake()

    def on_alive_tcl(self, sample) -> None:
        i = self.keys.building_of(sample.key_expr, self.n)   # BusError for a building that does not exist
        with self.cond:
            if is_put(sample):
                self.alive.add(i)
            else:
                self.alive.discard(i)
                self.assigned.pop(i, None)
                log.warning("plant: the agent of building %d went away at step %d", i, self.k)
            self.cond.notify_all()

    def on_alive_aggregator(self, sample) -> None:
        with self.cond:
            self.aggregator_alive = is_put(sample)
            if not self.aggregator_alive:
                log.warning("plant: the aggregator went away at step %d", self.k)
            self.cond.notify_all()

    # ------------------------------------------------------------------ messages
    @property
    def t(self) -> float:
        return self.k * self.dispatch_dt_s

    def publish_status(self, state: str) -> None:
        self.state = state
        with self.cond:
            joined = len(self.alive)
        self.pub_status.put(encode("plant_status", self.t, state=state, k=self.k, n_steps=self.n_steps,
                                   joined=joined, n=self.n))

    def readings_msg(self, quarter_end: dict | None, final: bool) -> bytes:
        p = self.plant
        r = p.readings()
        k = self.k
        q_global = k // self.dispatch_per_q
        sol = np.asarray(p.inputs.solar_w_m2[p.row], dtype=float).tolist() if p.row < len(p.inputs.outdoor_c) \
            else [0.0, 0.0, 0.0, 0.0]
        with self.cond:
            unhosted = [i for i in range(self.n) if i not in self.alive]
            self.alive_at_publish = set(self.alive)
        return encode(
            "readings", self.t, k=k, time=(self.start + dt.timedelta(seconds=self.t)).isoformat(),
            day=q_global // QUARTERS_PER_DAY, quarter=q_global % QUARTERS_PER_DAY,
            quarter_start=(k % self.dispatch_per_q == 0), final=final, market=self.market, n=self.n,
            unhosted=unhosted, air_c=r.air_c.tolist(), outdoor_c=float(r.outdoor_c), ground_c=float(p.ground_c),
            wind_m_s=float(p.wind_m_s), solar_w_m2=sol, supply_c=float(r.supply_c), return_c=float(r.return_c),
            node_supply_c=p.node_supply_c[p.measured_supply].tolist(),
            node_return_c=p.node_return_c[p.measured_return].tolist(),
            chp_kw=float(r.chp_kw), chp_delta_t_k=float(r.chp_delta_t_k), chp_supply_c=float(p.supply_temp_c),
            chp_return_c=float(p.chp_return_c), pump_head_kpa=float(p.pump_head_kpa),
            violation_kh=float(self.violation_kh + self.rec._viol), cleared_k=self.cleared_k,
            cleared_priority=self.cleared_priority, quarter_end=quarter_end)
