"""Quarter-hour records of a plant run (power, temperatures, comfort, losses), kept by whoever steps the plant."""
from __future__ import annotations

import numpy as np

from dhn.clock import QUARTERS_PER_DAY
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C

SERIES = ("chp_kw", "setpoint_kw", "mean_air_c", "min_air_c", "max_air_c", "violation_kh", "pipe_loss_kwh",
          "heat_kwh", "priority")


def band_of(plant) -> tuple[float, float]:
    """The run's comfort band (lo, hi) C: `plant.band_c` when the run set one (`--band`), else the paper's."""
    lo, hi = getattr(plant, "band_c", (COMFORT_MIN_C, COMFORT_MAX_C))
    return float(lo), float(hi)


class QuarterRecorder:
    """Accumulates each plant step and closes a quarter-hour record on `end_quarter`."""

    def __init__(self, days: int, n_buildings: int):
        nq = days * QUARTERS_PER_DAY
        self.series = {k: np.full(nq, np.nan) for k in SERIES}
        self.air_c = np.zeros((nq, n_buildings), dtype=np.float32)
        self.n_done = 0
        self._reset()

    def to_state(self) -> dict:
        """The records so far and the open quarter's accumulators, as plain values and arrays."""
        return {k: (dict(v) if k == "series" else v) for k, v in vars(self).items()}

    def load_state(self, state: dict) -> None:
        """Put `to_state` output back (into a recorder made for the same days and buildings)."""
        if set(state) != set(vars(self)):
            raise ValueError(f"quarter recorder state: fields {sorted(set(state) ^ set(vars(self)))} differ")
        for k, v in state.items():
            setattr(self, k, dict(v) if k == "series" else v)

    def _reset(self) -> None:
        self._e_chp = 0.0
        self._e_loss = 0.0
        self._viol = 0.0
        self._lo = np.inf
        self._hi = -np.inf
        self._air_sum = 0.0
        self._n = 0

    def after_step(self, plant) -> None:
        """Record one plant step (energy in kWh, comfort in K h outside the run's band)."""
        dt_h = plant.dt_s / 3600.0
        a = plant.air_c
        lo, hi = band_of(plant)
        self._e_chp += plant.chp_kw * dt_h
        self._e_loss += plant.pipe_loss_w / 1000.0 * dt_h
        self._viol += float(np.sum(np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0))) * dt_h
        self._lo = min(self._lo, float(a.min()))
        self._hi = max(self._hi, float(a.max()))
        self._air_sum += float(a.mean())
        self._n += 1

    def end_quarter(self, plant, setpoint_kw: float | None, priority: float | None) -> float:
        """Close quarter `n_done`; returns its mean CHP power, kW."""
        i = self.n_done
        s = self.series
        p_mean = self._e_chp / 0.25
        s["chp_kw"][i] = p_mean
        s["setpoint_kw"][i] = np.nan if setpoint_kw is None else setpoint_kw
        s["mean_air_c"][i] = self._air_sum / max(self._n, 1)  # time mean over the quarter
        s["min_air_c"][i] = self._lo
        s["max_air_c"][i] = self._hi
        s["violation_kh"][i] = self._viol
        s["pipe_loss_kwh"][i] = self._e_loss
        s["heat_kwh"][i] = self._e_chp
        s["priority"][i] = np.nan if priority is None else priority
        self.air_c[i] = plant.air_c
        self.n_done += 1
        self._reset()
        return p_mean

    def day_peak_kw(self, day: int) -> float:
        return float(np.nanmax(self.series["chp_kw"][day * QUARTERS_PER_DAY:(day + 1) * QUARTERS_PER_DAY]))
