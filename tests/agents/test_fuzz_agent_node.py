"""Malformed samples into the agent node (AgentNode on an in-memory session, declared exactly as over zenoh, so
wrapped by safe_callback as the node wraps them): every subscriber callback and the join-reply handling drop them,
nothing escapes, exactly one count per sample, the node's state untouched; valid samples are still taken afterwards.
"""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dhn.agents.node import AgentNode
from dhn.bus.keys import Keys
from dhn.bus.messages import encode
from tests.bus import fuzz_subscribers as fz
from tests.bus.fuzz_messages import FUZZ, PREFIX, N, malformed, pack

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_fuzz_agent_node")]
NODE = "agent"


def build_node() -> fz.NodeUnderTest:
    """An agent process of buildings 2 and 5 (of N), joined on an in-memory session."""
    s = fz.FakeSession()
    agent = AgentNode(s, fz.K, 2, name="fuzz", valve_timing="prompt")
    s.replies = [fz.get_reply(encode("join_reply", 0.0, buildings=[fz.building_dict(2), fz.building_dict(5)], n=N,
                                     dispatch_dt_s=60.0, plant_dt_s=60.0, k=0, reason=None))]
    assert agent.join(5.0) and agent.ids == [2, 5] and agent.n == N
    return agent, s, fz.locked_copy(agent.lock, lambda: {
        "bid_state": sorted(agent.bid_state), "stats": agent.stats, "last": agent.last_clear_k,
        "failover": agent.failover, "stop": agent.stop.is_set(), "puts": len(s.puts)})


ROWS, SEEN, _report, node, test_every_subscriber_drops_and_counts_malformed_samples = fz.node_tests(NODE, build_node)


@settings(FUZZ, max_examples=80)
@given(data=st.data())
def test_agent_join_reply_handling_drops_and_counts_malformed_replies(data):
    if data.draw(st.integers(0, 4)) == 0:    # valid, but more buildings than asked for
        payload = encode("join_reply", 0.0, buildings=[fz.building_dict(i) for i in (0, 1, 2)], n=N,
                         dispatch_dt_s=60.0, plant_dt_s=60.0, k=0, reason=None)
    else:
        payload = data.draw(malformed("join_reply"))[0]
    s = fz.FakeSession()
    agent = AgentNode(s, Keys(PREFIX), 2, name="fuzz")
    s.replies = [fz.get_reply(payload)]
    s.on_get = agent.stop.set                # one round of replies, then give up
    assert agent.join(5.0) is False
    assert agent.malformed.counts == {"join_reply": 1}
    assert agent.ids == [] and agent.pool is None and not s.subs and not s.puts
    SEEN[("malformed samples", "agent/join_reply", "")] += 1


def test_valid_samples_are_still_taken(node):
    """After all the garbage: the same callbacks take valid messages (nothing counted, the state moves on)."""
    agent, s_g, _ = node
    total = agent.malformed.total
    s_g.subs[fz.K.readings][0](fz.zsample(pack(fz.valid_readings(0)), fz.K.readings))
    assert sorted(k for k, _ in s_g.puts) == sorted([fz.K.bid(2), fz.K.bid(5)])
    s_g.subs[fz.K.clearing][0](fz.zsample(pack(fz.valid_clearing()), fz.K.clearing))
    assert sorted(k for k, _ in s_g.puts[2:]) == sorted([fz.K.valve(2), fz.K.valve(5)])
    assert agent.malformed.total == total
