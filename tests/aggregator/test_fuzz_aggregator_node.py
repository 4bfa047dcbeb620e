"""Malformed samples into the aggregator node (AggregatorNode on an in-memory session, declared exactly as over
zenoh, so wrapped by safe_callback as the node wraps them): every subscriber callback drops them, nothing escapes,
exactly one count per sample, the node's state untouched; valid samples are still taken afterwards.
"""
from __future__ import annotations

import pytest

from dhn.aggregator.logic import AggregatorLogic
from dhn.aggregator.node import AggregatorNode
from dhn.bus.messages import encode
from dhn.engine.simulate import make_controller
from dhn.substation import SUBSTATION_MAX_FLOW_KG_S
from tests.bus import fuzz_subscribers as fz
from tests.bus.fuzz_messages import N, pack

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_fuzz_aggregator_node")]
NODE = "aggregator"


def build_node() -> fz.NodeUnderTest:
    """The aggregator node (random controller) of a plant of N buildings on an in-memory session."""
    inputs, scenario, row = fz.first_day()
    logic = AggregatorLogic(make_controller("random", "arbitrage", scenario, 0), inputs, row, scenario.chp, 60.0,
                            max_flow_kg_s=2.0 * SUBSTATION_MAX_FLOW_KG_S * N)
    s = fz.FakeSession()
    agg = AggregatorNode(s, fz.K, logic, N)
    agg.declare()
    return agg, s, fz.locked_copy(agg.cond, lambda: {
        "bids": agg.bids, "alive": agg.alive, "dead": agg.dead, "pending": agg.pending, "stats": agg.stats,
        "k": agg.k, "queued": agg.readings_q.qsize(), "stop": agg.stop.is_set(), "puts": len(s.puts)})


ROWS, SEEN, _report, node, test_every_subscriber_drops_and_counts_malformed_samples = fz.node_tests(NODE, build_node)


def test_valid_samples_are_still_taken(node):
    """After all the garbage: the same callbacks take valid messages (nothing counted, the state moves on)."""
    agg, s_a, _ = node
    total = agg.malformed.total
    s_a.subs[fz.K.bids][0](fz.zsample(encode("bid", 0.0, k=0, id=3, mode="market", breaks=[0.4], levels=[0.05, 0.0]),
                                      fz.K.bid(3)))
    s_a.subs[fz.K.readings][0](fz.zsample(pack(fz.valid_readings(0)), fz.K.readings))
    s_a.subs["alive:" + fz.K.alive_tcls][0](fz.zsample(None, fz.K.alive_tcl(3)))
    assert agg.bids[0] == {3: ("market", 0.4, 0.05)} and agg.readings_q.qsize() == 1 and agg.alive == {3}
    assert agg.malformed.total == total
