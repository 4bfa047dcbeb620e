"""A group of TCL agents' logic over numpy arrays: the in-process runner's agents, and what one
swarm agent process runs for the K buildings it hosts (the same arithmetic either way)."""
from __future__ import annotations

import numpy as np

from dhn.agents.tcl import corner_priority, expected_flow_kg_s, valve_open
from dhn.agents.thermostat import Hysteresis
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C


class AgentPool:
    """Agents of buildings with these design heat loads (kW): bids, valve decisions, local thermostats,
    all on the run's comfort band `band_c` = (lo, hi) C."""

    def __init__(self, design_heat_kw: np.ndarray, nominal_supply_c: float, air_c: np.ndarray,
                 band_c: tuple[float, float] = (COMFORT_MIN_C, COMFORT_MAX_C)):
        self.design_heat_kw = np.asarray(design_heat_kw, dtype=float)
        self.nominal_supply_c = float(nominal_supply_c)
        self.band_c = (float(band_c[0]), float(band_c[1]))
        self.hysteresis = Hysteresis(np.asarray(air_c, dtype=float), *self.band_c)
        self.corner = np.zeros_like(self.design_heat_kw)
        self.flow = np.zeros_like(self.design_heat_kw)

    def bids(self, r) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's bid (corner priority, expected open-valve flow L_d in kg/s) from its readings."""
        self.corner = corner_priority(r.air_c, *self.band_c)
        self.flow = expected_flow_kg_s(r.outdoor_c, self.design_heat_kw, self.nominal_supply_c)
        return self.corner, self.flow

    def valves(self, priority: float) -> np.ndarray:
        """Valve states for the cleared priority (open where the bid at p* is positive)."""
        return valve_open(self.corner, self.flow, priority)

    def thermostat(self, r) -> np.ndarray:
        """Valve states of the local hysteresis thermostats (default controller, failover)."""
        return self.hysteresis.update(r.air_c)
