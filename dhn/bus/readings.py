"""Readings: what the plant's sensors give the agents and the aggregator at a dispatch instant."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Readings:
    """Thermostat air temperatures (building order), weather, network temperatures, CHP power."""

    air_c: np.ndarray
    outdoor_c: float
    supply_c: float          # mean at the measured supply nodes
    return_c: float          # mean at the measured return nodes
    chp_kw: float
    chp_delta_t_k: float     # CHP supply minus return temperature
