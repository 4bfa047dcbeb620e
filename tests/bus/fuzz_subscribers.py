"""The subscriber side of bus fuzzing (not collected: no test_ prefix): an in-memory session the real nodes declare on
exactly as over zenoh, the table of every subscription a node declares, and malformed samples for each.

Each node's callbacks are fuzzed in its own folder (tests/plant_sim, tests/aggregator, tests/agents,
tests/monitor: test_fuzz_*_node.py, each over `subscribers_of(its node)`); tests/bus/test_fuzz_subscriptions.py
checks that together they cover every subscription the nodes declare.
"""
from __future__ import annotations

import collections
import copy
import datetime as dt
from collections.abc import Callable
from types import SimpleNamespace

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from dhn.bus import messages as bus
from dhn.bus.keys import Keys
from dhn.bus.messages import VERSION
from dhn.plant_sim.catalog import load_data_and_scenario
from dhn.plant_sim.data import InputSeries
from dhn.plant_sim.scenario import Scenario
from tests.bus.fuzz_messages import BAD_IDS, FUZZ, N_STEPS, PREFIX, N, malformed, pack, print_seen, valid


class _Entity:
    def undeclare(self):
        pass


class FakeSession:
    """What the nodes use of a zenoh session, in memory: declared callbacks by key, published payloads."""

    def __init__(self):
        self.subs: dict[str, list] = {}
        self.queryables: dict[str, object] = {}
        self.puts: list[tuple[str, bytes]] = []
        self.replies: list = []
        self.on_get = None

    def declare_publisher(self, key, **kw):
        s = self

        class Pub(_Entity):
            def put(self, payload, **kw):
                s.puts.append((key, bytes(payload)))
        return Pub()

    def declare_subscriber(self, key, cb, **kw):
        self.subs.setdefault(str(key), []).append(cb)
        return _Entity()

    def declare_queryable(self, key, cb, **kw):
        self.queryables[str(key)] = cb
        return _Entity()

    def liveliness(self):
        s = self

        class Lv:
            def declare_subscriber(self, key, cb, history=False, **kw):
                s.subs.setdefault("alive:" + str(key), []).append(cb)
                return _Entity()

            def declare_token(self, key):
                return _Entity()

            def get(self, key, **kw):
                return []
        return Lv()

    def get(self, key, payload=None, **kw):
        out = list(self.replies)
        if self.on_get is not None:
            self.on_get()
        return out

    def zid(self):
        return "fuzz"

    def close(self):
        pass


NodeUnderTest = tuple[object, FakeSession, Callable[[], dict]]
"""(node, the session it declared on, state(): a deep copy of what a dropped sample must leave untouched)"""


def locked_copy(lock, read: Callable[[], dict]) -> Callable[[], dict]:
    """The state() of a NodeUnderTest: a deep copy of read(), taken holding the node's `lock`."""
    def state() -> dict:
        with lock:
            return copy.deepcopy(read())
    return state


def first_day() -> tuple[InputSeries, Scenario, int]:
    """(inputs, scenario, row) the plant and the aggregator are fuzzed on: the embedded default data and scenario
    of N buildings, and the row of 1 January 2014."""
    inputs, scenario = load_data_and_scenario(None, None, N)
    return inputs, scenario, inputs.row_of(dt.date(2014, 1, 1))


def zsample(payload: bytes | None, key: str, put: bool = True):
    """A zenoh sample as a subscriber callback receives it (put False: a DELETE)."""
    return SimpleNamespace(payload=zenoh.ZBytes(b"" if payload is None else payload), key_expr=key,
                           kind=zenoh.SampleKind.PUT if put else zenoh.SampleKind.DELETE, attachment=None)


def building_dict(i: int) -> dict:
    """Building i of a join reply."""
    return {"id": i, "design_heat_kw": 8.0, "nominal_supply_c": 70.0, "air_c": 20.0, "valve_open": False}


def get_reply(payload: bytes):
    """A reply to a session's get carrying payload."""
    return SimpleNamespace(ok=SimpleNamespace(payload=zenoh.ZBytes(payload)), err=None)


def valid_readings(k: int, market: bool = True) -> dict:
    """A valid readings message of step k from a plant of N buildings."""
    return {"v": VERSION, "kind": "readings", "t": 60.0 * k, "k": k, "time": "2014-01-01T00:00:00", "day": 0,
            "quarter": 0, "quarter_start": k == 0, "final": False, "market": market, "n": N, "unhosted": [],
            "air_c": [20.0] * N, "outdoor_c": 3.0, "ground_c": 10.0, "wind_m_s": 4.0, "solar_w_m2": [0.0] * 4,
            "supply_c": 70.0, "return_c": 40.0, "node_supply_c": [70.0], "node_return_c": [40.0], "chp_kw": 500.0,
            "chp_delta_t_k": 30.0, "chp_supply_c": 70.0, "chp_return_c": 40.0, "pump_head_kpa": 100.0,
            "violation_kh": 0.0, "cleared_k": -1, "cleared_priority": None, "quarter_end": None}


K = Keys(PREFIX)
# (node, subscription as declared, its counting label, payload kind; None: a liveliness subscription)
SUBSCRIBERS = [
    ("plant", K.valves, "valve", "valve"), ("plant", K.clearing, "clearing", "clearing"),
    ("plant", K.setpoint, "setpoint", "setpoint"), ("plant", "alive:" + K.alive_tcls, "liveliness", None),
    ("aggregator", K.bids, "bid", "bid"), ("aggregator", K.readings, "readings", "readings"),
    ("aggregator", K.plant_status, "plant_status", "plant_status"),
    ("aggregator", "alive:" + K.alive_tcls, "liveliness", None),
    ("agent", K.readings, "readings", "readings"), ("agent", K.clearing, "clearing", "clearing"),
    ("agent", K.plant_status, "plant_status", "plant_status"),
    ("monitor", K.readings, "readings", "readings"), ("monitor", K.setpoint, "setpoint", "setpoint"),
    ("monitor", K.clearing, "clearing", "clearing"), ("monitor", K.plant_status, "plant_status", "plant_status"),
    ("monitor", K.aggregator_status, "aggregator_status", "aggregator_status"),
    ("monitor", "alive:" + K.alive_all, "liveliness", None),
]
# exact keys without payload: nothing in them to be malformed
EXEMPT = {("plant", "alive:" + K.alive_aggregator), ("agent", "alive:" + K.alive_plant)}


def key_for(kind: str, i: int | str) -> str:
    """The key a message of `kind` is published on (building i for a bid or a valve)."""
    return {"bid": K.bid, "valve": K.valve}[kind](i) if kind in ("bid", "valve") else {
        "readings": K.readings, "clearing": K.clearing, "setpoint": K.setpoint, "plant_status": K.plant_status,
        "aggregator_status": K.aggregator_status}[kind]


@st.composite
def bad_sample(draw, node: str, kind: str | None):
    """A sample the subscriber (of `node`, for `kind`; None: liveliness) must drop: (payload, key, put, why)."""
    if kind is None:
        put = draw(st.booleans())
        if node == "monitor" and draw(st.booleans()):
            return None, f"{PREFIX}/alive/" + draw(st.sampled_from(["x", "tcl", "plant/1", "tcl/1/2", "agent/3",
                                                                     "aggregator/x", "monitor", "concentrator"])), \
                put, "unknown token"
        return None, K.alive_tcl(draw(st.sampled_from(BAD_IDS))), put, "no such building"
    how = draw(st.sampled_from(["payload", "payload", "payload", "key", "late"]))
    if how == "key" and kind in ("bid", "valve"):
        m = draw(valid(kind))
        other = draw(st.sampled_from(BAD_IDS + [str(j) for j in range(N) if j != m["id"]]))
        return pack(m), key_for(kind, other), True, "key"
    if how == "late" and node == "plant" and kind in ("valve", "clearing", "setpoint"):
        m = draw(valid(kind))
        m["k"] = draw(st.integers(N_STEPS + 1, bus.MAX_STEP))
        return pack(m), key_for(kind, m.get("id", 0)), True, "after the last step"
    # the monitor knows no n (but for the award of a clearing): only what is malformed for any receiver
    if node == "monitor" and kind != "clearing":
        payload, why, _ = draw(malformed(kind).filter(lambda x: not x[2]))
    else:
        payload, why, _ = draw(malformed(kind))
    return payload, key_for(kind, draw(st.integers(0, N - 1))), True, why


def assert_dropped_once(node, label, state, before_state, before_counts, before_total):
    """One more count under `label`, no handler error, the node's state as before."""
    assert node.malformed.total == before_total + 1
    assert node.malformed.counts.get(label, 0) == before_counts.get(label, 0) + 1
    assert not [k for k in node.malformed.counts if "handler error" in k], node.malformed.counts
    assert state() == before_state


def subscribers_of(name: str) -> list[tuple]:
    """The rows of SUBSCRIBERS for one node."""
    return [row for row in SUBSCRIBERS if row[0] == name]


def valid_clearing(k: int = 0) -> dict:
    """A valid clearing of step k for N buildings (half awarded)."""
    return {"v": VERSION, "kind": "clearing", "t": 0.0, "k": k, "priority": 0.3, "setpoint_kw": 500.0,
            "flow_target_kg_s": 1.0, "bids": N, "missing": 0, "award": "10" * (N // 2)}


def drop_one_bad_sample(under_test: NodeUnderTest, name: str, key: str, label: str, kind: str | None, data,
                        seen: collections.Counter) -> None:
    """Feed the callback of `key` one bad sample drawn from `data`: nothing escapes, exactly one count, state kept."""
    node, s, state = under_test
    cb = s.subs[key][0]
    payload, k, put, why = data.draw(bad_sample(name, kind))
    before, counts, total = state(), dict(node.malformed.counts), node.malformed.total
    cb(zsample(payload, k, put))            # nothing escapes
    assert_dropped_once(node, label, state, before, counts, total)
    seen[("malformed samples", f"{name}/{label}", why.split(":")[0])] += 1


def node_tests(name: str, build_node: Callable[[], NodeUnderTest]):
    """What every node's fuzz module shares, for it to bind at module level: (its SUBSCRIBERS rows, the counter of
    what was sent, the fixture printing it at the end, the module-scoped `node` fixture, the test feeding one bad
    sample to each of its subscriptions)."""
    rows = subscribers_of(name)
    seen: collections.Counter = collections.Counter()   # (test, kind, mutation) -> messages, printed at the end

    @pytest.fixture(scope="module", autouse=True)
    def _report():
        yield
        print_seen(seen)

    @pytest.fixture(scope="module")
    def node() -> NodeUnderTest:
        return build_node()

    @pytest.mark.parametrize("name, key, label, kind", rows, ids=[f"{s[0]}-{s[2]}" for s in rows])
    @settings(FUZZ, max_examples=60)
    @given(data=st.data())
    def test_every_subscriber_drops_and_counts_malformed_samples(node, name, key, label, kind, data):
        drop_one_bad_sample(node, name, key, label, kind, data, seen)

    return rows, seen, _report, node, test_every_subscriber_drops_and_counts_malformed_samples
