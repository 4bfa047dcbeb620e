"""A learned model of the cluster's response: the measured mean air temperature as a sum of low-pass
filtered inputs (an output-error model on a bank of first-order filters), fitted by least squares.

    y_{k+1} = sum_i sum_m theta_im F_im,k + sum_j (beta_j sin + gamma_j cos)(2 pi j t_k / 24 h)
              + sum_m eta_m exp(-k dt / tau_m) + c,
    F_im,k = F_im,k-1 + alpha_m (u_i,k - F_im,k-1),   alpha_m = 1 - exp(-dt / tau_m)

y the mean thermostat air temperature (C) at the end of quarter k; the inputs u_i: the measured mean
CHP thermal power over the quarter (kW), the outdoor temperature, the four facades' irradiance, the
wind speed times (20 C - outdoor) (infiltration). Three harmonics of the time of day take the internal
gains' and the pipe loss's daily shape; they enter unfiltered, since a filtered sinusoid is the same
sinusoid shifted. The buildings are linear RC networks, so their mean air
temperature is a sum of first-order responses to each input; a bank of time constants from 15 min to
days (FILTER_TAU_H) spans them without knowing any of the buildings' parameters. The exp terms take the
unknown initial state's decay. Unlike an ARX model (which regresses on past temperatures and drifts
over a day-long prediction: 0.19 K RMSE at 24 h, against 0.03 K here, docs/RESULTS.md) the model is
simulated from its inputs alone, so its errors do not compound.

For a given filter state the prediction over the next n quarters is affine in the n future powers,
T_air = free + gain @ P (the condensed form aggregator.mpc.solve_lp takes), gain lower-triangular
Toeplitz: the power's impulse response.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FILTER_TAU_H = (0.25, 1.0, 4.0, 16.0, 64.0)
RIDGE = 1e-6
"""Relative Tikhonov weight (times the mean squared regressor and the number of rows)."""
HARMONICS = 3
QUARTER_H = 0.25
WIND_REF_C = 20.0


@dataclass(frozen=True)
class Weather:
    """The exogenous inputs on the quarter-hour grid (rows of plant_sim.data.InputSeries)."""

    outdoor_c: np.ndarray
    solar_w_m2: np.ndarray   # (n, 4)
    wind_m_s: np.ndarray


def exogenous(weather: Weather) -> np.ndarray:
    """(n, 6) the filtered inputs other than the power: outdoor C, the facades' W/m2, wind x (20 C - outdoor)."""
    t = np.asarray(weather.outdoor_c, dtype=float)
    return np.column_stack([t, np.asarray(weather.solar_w_m2, dtype=float),
                            np.asarray(weather.wind_m_s, dtype=float) * (WIND_REF_C - t)])


def daily_harmonics(quarter_of_day: np.ndarray) -> np.ndarray:
    """(n, 2 HARMONICS) sin and cos of the time of day's first harmonics, at each quarter's middle."""
    phase = 2.0 * np.pi * (np.asarray(quarter_of_day, dtype=float) + 0.5) / 96.0
    return np.column_stack([f(h * phase) for h in range(1, HARMONICS + 1) for f in (np.sin, np.cos)])


class FilterBankModel:
    """Output-error model of the mean air temperature on a filter bank (see the module doc), in
    scikit-learn's style: `fit(...)` returns self; `advance` carries the filters along the measured
    quarters after the fit; `predict_affine` gives the condensed prediction from there."""

    def __init__(self, tau_h: tuple[float, ...] = FILTER_TAU_H, ridge: float = RIDGE):
        self.tau_h = np.asarray(tau_h, dtype=float)
        if self.tau_h.size == 0 or np.any(self.tau_h <= 0):
            raise ValueError(f"FilterBankModel: time constants must be positive, got {tau_h}")
        self.alphas = 1.0 - np.exp(-QUARTER_H / self.tau_h)
        self.ridge = float(ridge)
        self.coef_: np.ndarray | None = None
        self.rmse_c_: float | None = None
        self.filters_: np.ndarray | None = None   # (inputs, taus) after the last quarter seen
        self.k_: int = 0                           # quarters seen since the first
        self.quarter_: int = 0                     # quarter of the day of the last one

    def _features(self, f: np.ndarray, k: np.ndarray, quarter_of_day: np.ndarray) -> np.ndarray:
        """Regressor rows from filter states (m, inputs, taus) at quarter indices k (m,) of the day's
        quarters `quarter_of_day` (m,)."""
        decay = np.exp(-np.asarray(k, dtype=float)[:, None] * QUARTER_H / self.tau_h[None, :])
        return np.column_stack([f.reshape(f.shape[0], -1), daily_harmonics(quarter_of_day), decay,
                                np.ones(len(k))])

    def _run(self, u: np.ndarray, f0: np.ndarray) -> np.ndarray:
        """Filter states (n, inputs, taus) after each row of the inputs u (n, inputs), from f0."""
        out = np.empty((u.shape[0],) + f0.shape)
        f = f0.copy()
        a = self.alphas[None, :]
        for k in range(u.shape[0]):
            f = f + a * (u[k][:, None] - f)
            out[k] = f
        return out

    def fit(self, air_c: np.ndarray, power_kw: np.ndarray, weather: Weather, quarter_of_day: np.ndarray,
            skip_quarters: int = 4) -> FilterBankModel:
        """Fit on n consecutive quarters from the first one recorded: `air_c` (n + 1,) the mean air at each
        quarter's start and the last one's end, `power_kw` (n,), `weather` and `quarter_of_day` (n,) of the
        same quarters. The first `skip_quarters` rows (filters just started) are left out of the fit."""
        y = np.asarray(air_c, dtype=float)
        p = np.asarray(power_kw, dtype=float)
        n = p.size
        if y.size != n + 1:
            raise ValueError(f"air_c needs {n + 1} values for {n} quarters, got {y.size}")
        if n <= skip_quarters + 1:
            raise ValueError(f"FilterBankModel: {n} quarters are too few to fit")
        u = np.column_stack([p, exogenous(weather)])
        f0 = np.repeat(u[0][:, None], self.tau_h.size, axis=1)
        f = self._run(u, f0)
        x = self._features(f, np.arange(n), quarter_of_day)[skip_quarters:]
        target = y[1:][skip_quarters:]
        scale = np.sqrt(np.mean(x ** 2, axis=0)) + 1e-12
        xn = x / scale
        gram = xn.T @ xn + self.ridge * xn.shape[0] * np.eye(xn.shape[1])
        self.coef_ = np.linalg.solve(gram, xn.T @ target) / scale
        self.rmse_c_ = float(np.sqrt(np.mean((x @ self.coef_ - target) ** 2)))
        self.filters_, self.k_, self.quarter_ = f[-1], n, int(np.asarray(quarter_of_day)[-1])
        return self

    def advance(self, power_kw: float, weather: Weather, quarter_of_day: np.ndarray) -> None:
        """Carry the filters over one more measured quarter (weather and quarter_of_day of one row)."""
        if self.filters_ is None:
            raise RuntimeError("FilterBankModel: advance before fit")
        u = np.r_[float(power_kw), exogenous(weather)[0]]
        self.filters_ = self.filters_ + self.alphas[None, :] * (u[:, None] - self.filters_)
        self.k_ += 1
        self.quarter_ = int(np.asarray(quarter_of_day)[0])

    def output_c(self) -> float:
        """The model's mean air temperature now (after the last quarter seen)."""
        x = self._features(self.filters_[None], np.array([self.k_ - 1]), np.array([self.quarter_]))
        return float((x @ self.coef_)[0])

    def predict_affine(self, weather: Weather, quarter_of_day: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model air temperature at the end of each of the next n quarters from the current filter state,
        T = free + gain @ P: free with no power, gain (n, n) lower triangular (the power's impulse
        response)."""
        if self.coef_ is None:
            raise RuntimeError("FilterBankModel: predict before fit")
        n = len(quarter_of_day)
        u = np.column_stack([np.zeros(n), exogenous(weather)])
        f = self._run(u, self.filters_)
        free = self._features(f, self.k_ + np.arange(n), quarter_of_day) @ self.coef_
        theta_p = self.coef_[:self.tau_h.size]     # the power's filters come first
        h = np.arange(n)
        impulse = (theta_p[None, :] * self.alphas[None, :] * (1.0 - self.alphas[None, :]) ** h[:, None]).sum(axis=1)
        lag = h[:, None] - h[None, :]
        gain = np.where(lag >= 0, impulse[np.clip(lag, 0, None)], 0.0)
        return free, gain
