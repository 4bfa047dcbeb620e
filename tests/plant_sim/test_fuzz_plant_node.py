"""Malformed samples into the plant node (PlantNode on an in-memory session, declared exactly as over zenoh, so
wrapped by safe_callback as the node wraps them): every subscriber callback and the join queryable drop them,
nothing escapes, exactly one count per sample, the node's state untouched; valid samples are still taken afterwards.
"""
from __future__ import annotations

import datetime as dt
from types import SimpleNamespace

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from dhn.bus.messages import VERSION, decode, encode
from dhn.plant_sim.node import PlantNode
from dhn.plant_sim.plant import Plant
from tests.bus import fuzz_subscribers as fz
from tests.bus.fuzz_messages import FUZZ, N_STEPS, malformed, pack

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_fuzz_plant_node")]
NODE = "plant"


def build_node() -> fz.NodeUnderTest:
    """The plant node of N buildings for one day on an in-memory session, declared as over zenoh."""
    inputs, scenario, row = fz.first_day()
    s = fz.FakeSession()
    plant = PlantNode(s, fz.K, Plant(scenario, inputs, row, seed=0, dt_s=60.0), days=1, dispatch_dt_s=60.0,
                      market=True, start=dt.date(2014, 1, 1))
    plant.n_steps = N_STEPS    # as run() sets it before declaring
    plant.declare()
    attrs = ("valve_cmds", "clearings", "setpoints", "alive", "assigned", "stats", "valve_count", "aggregator_alive",
             "k")
    return plant, s, fz.locked_copy(plant.cond, lambda: {a: getattr(plant, a) for a in attrs})


ROWS, SEEN, _report, node, test_every_subscriber_drops_and_counts_malformed_samples = fz.node_tests(NODE, build_node)


@settings(FUZZ, max_examples=80)
@given(data=st.data())
def test_plant_join_queryable_drops_and_counts_malformed_queries(node, data):
    plant, s, state = node
    on_join = s.queryables[fz.K.join]
    payload = None if data.draw(st.integers(0, 9)) == 0 else data.draw(malformed("join"))[0]
    replies = []
    q = SimpleNamespace(payload=None if payload is None else zenoh.ZBytes(payload), key_expr=fz.K.join,
                        reply=lambda key, p, **kw: replies.append(decode(p, "join_reply")))
    before, counts, total = state(), dict(plant.malformed.counts), plant.malformed.total
    on_join(q)
    fz.assert_dropped_once(plant, "join", state, before, counts, total)
    assert len(replies) == 1 and replies[0]["buildings"] == [] and replies[0]["reason"]
    SEEN[("malformed samples", "plant/join", "")] += 1


def test_valid_samples_are_still_taken(node):
    """After all the garbage: the same callbacks take valid messages (nothing counted, the state moves on)."""
    plant, ps, _ = node
    total = plant.malformed.total
    setpoint = {"v": VERSION, "kind": "setpoint", "t": 0.0, "k": 0, "day": 0, "quarter": 0, "market": True,
                "setpoint_kw": 500.0, "price_eur_mwh": 40.0, "lambda_eur_mwh": 20.0}
    ps.subs[fz.K.valves][0](fz.zsample(encode("valve", 0.0, k=0, id=3, open=True, mode="thermostat"), fz.K.valve(3)))
    ps.subs[fz.K.clearing][0](fz.zsample(pack(fz.valid_clearing()), fz.K.clearing))
    ps.subs[fz.K.setpoint][0](fz.zsample(pack(setpoint), fz.K.setpoint))
    ps.subs["alive:" + fz.K.alive_tcls][0](fz.zsample(None, fz.K.alive_tcl(3)))
    assert plant.valve_cmds[0] == {3: (True, "thermostat")} and 0 in plant.clearings and 0 in plant.setpoints
    assert plant.alive == {3}
    assert plant.malformed.total == total
