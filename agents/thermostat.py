"""Local hysteresis thermostat: the default controller, an agent's failover and the substation watchdog."""
from __future__ import annotations

import numpy as np

from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C


class Hysteresis:
    """Valve opens below `low_c`, closes above `high_c`, keeps its state in between (vectorised)."""

    def __init__(self, air_c: np.ndarray, low_c: float = COMFORT_MIN_C, high_c: float = COMFORT_MAX_C):
        self.low_c = low_c
        self.high_c = high_c
        self.valve_open = np.asarray(air_c) < 0.5 * (low_c + high_c)

    def update(self, air_c: np.ndarray) -> np.ndarray:
        """New valve states for these air temperatures (the array is kept and returned)."""
        self.valve_open = np.where(air_c < self.low_c, True, np.where(air_c > self.high_c, False, self.valve_open))
        return self.valve_open
