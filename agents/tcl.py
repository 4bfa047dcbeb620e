"""A TCL agent's pure logic: state of charge, corner priority, bid, valve decision.

Vectorised over buildings (numpy only; arithmetic and clipping, bit-identical scalar or batched).
SoC = (T_a - T_min) / (T_max - T_min); p_c = 1 - SoC; b(p) = L_d (1 - H(p - p_c)).
Below T_min (SoC < 0) p_c > 1, so the bid holds L_d at every priority in [0, 1]; above T_max
(SoC > 1) p_c < 0 and it asks for nothing. L_d is the agent's estimate of its open-valve flow,
from the heating curve and the substation law with its design data (common/substation.py).
"""
from __future__ import annotations

import numpy as np

from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C
from dhn.substation import open_flow_kg_s


def state_of_charge(air_c, t_min_c: float = COMFORT_MIN_C, t_max_c: float = COMFORT_MAX_C):
    """Position of the air temperature in the comfort band (0 at T_min, 1 at T_max; not clipped)."""
    return (np.asarray(air_c, dtype=float) - t_min_c) / (t_max_c - t_min_c)


def corner_priority(air_c, t_min_c: float = COMFORT_MIN_C, t_max_c: float = COMFORT_MAX_C):
    """p_c = 1 - SoC: the priority above which the agent no longer asks for flow."""
    return 1.0 - state_of_charge(air_c, t_min_c, t_max_c)


def expected_flow_kg_s(outdoor_c, design_heat_kw, nominal_supply_c: float = 70.0):
    """L_d: the flow the agent expects to draw with its valve open, kg/s."""
    return open_flow_kg_s(outdoor_c, nominal_supply_c, design_heat_kw)


def valve_open(corner, flow_kg_s, cleared_priority: float):
    """The valve opens when the bid at the cleared priority is positive: p* < p_c and L_d > 0."""
    return (np.asarray(cleared_priority) < np.asarray(corner)) & (np.asarray(flow_kg_s) > 0.0)
