"""Malformed samples into the monitor (MonitorState attached to an in-memory session, declared exactly as over
zenoh, so wrapped by safe_callback): every subscriber callback drops them, nothing escapes, exactly one count per
sample, the monitor's state untouched; valid samples are still taken afterwards.
"""
from __future__ import annotations

import pytest

from dhn.monitor.live import MonitorState, attach
from tests.bus import fuzz_subscribers as fz
from tests.bus.fuzz_messages import pack

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_fuzz_monitor_node")]
NODE = "monitor"


def build_node() -> fz.NodeUnderTest:
    """The monitor on an in-memory session, after one valid readings message (so it knows the plant's n)."""
    s = fz.FakeSession()
    mon = MonitorState(fz.K)
    attach(s, fz.K, mon)
    s.subs[fz.K.readings][0](fz.zsample(pack(fz.valid_readings(0)), fz.K.readings))   # the monitor now knows n
    assert mon.readings is not None and mon.malformed.total == 0
    attrs = ("readings", "setpoint", "clearing", "plant_status", "aggregator_status", "alive", "n_readings")
    return mon, s, fz.locked_copy(mon.lock, lambda: {a: getattr(mon, a) for a in attrs})


ROWS, SEEN, _report, node, test_every_subscriber_drops_and_counts_malformed_samples = fz.node_tests(NODE, build_node)


def test_valid_samples_are_still_taken(node):
    """After all the garbage: the same callbacks take valid messages (nothing counted, the state moves on)."""
    mon, s_m, _ = node
    total = mon.malformed.total
    s_m.subs[fz.K.clearing][0](fz.zsample(pack(fz.valid_clearing()), fz.K.clearing))
    s_m.subs["alive:" + fz.K.alive_all][0](fz.zsample(None, fz.K.alive_tcl(3)))
    assert mon.clearing["priority"] == 0.3 and fz.K.alive_tcl(3) in mon.alive
    assert mon.malformed.total == total
