"""Heating curve and substation flow law, shared by the plant (the substation's flow regulator)
and the agents (their estimate L_d of the flow they draw when their valve is open).

Only arithmetic and clipping are used here, so scalar and vectorised calls give bit-identical
results (the in-process runner and the swarm must produce the same trajectory).
"""
from __future__ import annotations

import numpy as np

from dhn.physics import DESIGN_INDOOR_C, DESIGN_OUTDOOR_C, WATER_CP_J_KG_K

HEATING_CURVE_DESIGN_C: float = 45.0
"""Heating-system set temperature at the design outdoor temperature (-8 C), C."""
HEATING_CURVE_MIN_C: float = 25.0
"""Lowest heating-system set temperature (mild weather), C."""
SUBSTATION_OVERSIZE: float = 1.6
"""Ratio of substation capacity to the building's heat load at the same outdoor temperature."""
SUBSTATION_MIN_FLOW_KG_S: float = 0.02
SUBSTATION_MAX_FLOW_KG_S: float = 0.25


def heating_curve_c(outdoor_c):
    """Indoor heating-system set temperature (the heat exchanger's primary outlet target), C.

    Linear from 45 C at -8 C outside to 20 C at 20 C outside, clipped to [25, 45] C.
    """
    span = DESIGN_INDOOR_C - DESIGN_OUTDOOR_C
    t = DESIGN_INDOOR_C + (HEATING_CURVE_DESIGN_C - DESIGN_INDOOR_C) * (DESIGN_INDOOR_C - outdoor_c) / span
    return np.clip(t, HEATING_CURVE_MIN_C, HEATING_CURVE_DESIGN_C)


def capacity_kw(outdoor_c, design_heat_kw):
    """Heat the substation is commissioned to deliver, kW: its design capacity (oversize x design load),
    whatever the outdoor temperature (the heating curve only moves the return-temperature target)."""
    return SUBSTATION_OVERSIZE * design_heat_kw + 0.0 * outdoor_c


def open_flow_kg_s(outdoor_c, supply_c, design_heat_kw):
    """Primary flow drawn with the valve open, kg/s: the flow whose outlet meets the heating curve,
    m = Q_cap / (c_p (T_supply - T_curve)), clipped to the substation's flow range."""
    dt_k = np.maximum(supply_c - heating_curve_c(outdoor_c), 5.0)
    m = capacity_kw(outdoor_c, design_heat_kw) * 1000.0 / (WATER_CP_J_KG_K * dt_k)
    return np.clip(m, SUBSTATION_MIN_FLOW_KG_S, SUBSTATION_MAX_FLOW_KG_S)
