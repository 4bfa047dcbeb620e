"""State features from what is practically measurable (the paper's x_t) and the learner's choice of them."""
from __future__ import annotations

import numpy as np

BASE_FEATURES = ("quarter_hour", "mean_air_c", "outdoor_c", "supply_c", "return_c")
HISTORY_FEATURES = ("mean_air_ema6h_c", "chp_ema6h_kw")
MEASURED_FEATURES = BASE_FEATURES + HISTORY_FEATURES
"""Everything the aggregator computes each quarter-hour: the paper's x_t plus two 6-h histories."""
FLOW_DRIVEN_FEATURES = ("supply_c", "return_c", "chp_ema6h_kw")
"""Rise with the flow the learner asks for, and across days with the demand of cold weather (README,
"What limits the learner"): a Q fitted on them reads heat put in now as a colder day ahead."""
ARBITRAGE_FEATURES = tuple(f for f in MEASURED_FEATURES if f not in FLOW_DRIVEN_FEATURES)
"""The arbitrage learner's state x_t: quarter-hour, mean air temperature, outdoor temperature, 6-h EMA
of the mean air temperature."""
HISTORY_TAU_H = 6.0
PEAK_FEATURES = ("initial_mean_air_c", "expected_mean_outdoor_c")


def arbitrage_state(quarter: int, air_c: np.ndarray, outdoor_c: float, supply_c: float, return_c: float) -> np.ndarray:
    """The measured base of x_t (BASE_FEATURES): quarter-hour of day, mean thermostat air temperature,
    outdoor temperature, mean supply temperature at the measured supply nodes, mean return temperature at
    the measured return nodes."""
    return np.array([float(quarter), float(np.mean(air_c)), float(outdoor_c), float(supply_c), float(return_c)])


def peak_state(air_c: np.ndarray, expected_mean_outdoor_c: float) -> np.ndarray:
    """x_day = (initial mean indoor temperature, expected daily mean outdoor temperature)."""
    return np.array([float(np.mean(air_c)), float(expected_mean_outdoor_c)])


def feature_columns(features: tuple[str, ...]) -> list[int]:
    """Columns of MEASURED_FEATURES that make up a learner state `features` (quarter_hour first)."""
    unknown = [f for f in features if f not in MEASURED_FEATURES]
    if unknown:
        raise ValueError(f"state features {unknown} are not among the measured ones {list(MEASURED_FEATURES)}")
    if not features or features[0] != "quarter_hour":
        raise ValueError(f"a learner state starts with quarter_hour, got {list(features)}")
    return [MEASURED_FEATURES.index(f) for f in features]


class History:
    """Exponential moving averages (time constant 6 h, updated each quarter-hour) of the mean air
    temperature and the CHP power: measurable history standing in for the envelope's stored heat,
    which the instantaneous air temperature does not show.  `features` picks the state handed to
    the controller from MEASURED_FEATURES."""

    def __init__(self, tau_h: float = HISTORY_TAU_H, features: tuple[str, ...] = ARBITRAGE_FEATURES):
        self.alpha = 1.0 - float(np.exp(-0.25 / tau_h))
        self.air_c: float | None = None
        self.chp_kw: float | None = None
        self.columns = feature_columns(tuple(features))

    def update(self, mean_air_c: float, chp_kw: float) -> None:
        if self.air_c is None:
            self.air_c, self.chp_kw = float(mean_air_c), float(chp_kw)
            return
        self.air_c += self.alpha * (float(mean_air_c) - self.air_c)
        self.chp_kw += self.alpha * (float(chp_kw) - self.chp_kw)

    def features(self, x_base: np.ndarray) -> np.ndarray:
        """The controller's state: the chosen features of the base features plus the history."""
        air = x_base[1] if self.air_c is None else self.air_c
        chp = 0.0 if self.chp_kw is None else self.chp_kw
        return np.r_[x_base, air, chp][self.columns]
