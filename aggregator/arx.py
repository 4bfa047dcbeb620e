"""A learned model of the cluster's response: an ARX (auto-regressive, exogenous inputs) model of the
measured mean air temperature, fitted by least squares on the quarter-hours recorded so far.

    y_{k+1} = sum_i a_i y_{k-i} + sum_j b_j P_{k-j} + sum_m c_m F_m,k + d T_k + e . G_k
              + f w_k (y_k - T_k) + g_{h(k)}

y the mean thermostat air temperature (C) at the start of quarter k, P the measured mean CHP thermal
power over it (kW), F_m the power low-pass filtered with time constant tau_m (the envelope's slow
charge, which a few lags cannot hold), T the outdoor temperature, G the four facades' irradiance
(W/m2), w the wind speed (infiltration grows with it), g one term per hour of the day (internal gains
and the pipe loss's daily shape). Nothing of the buildings' parameters is used: only what the
aggregator measures and the weather (perfectly forecast, as for every other arm).

For a given history the prediction over the next n quarters is affine in the n future powers,
T_air = free + gain @ P (the condensed form aggregator.mpc.solve_lp takes): every quantity is carried
as a vector of its constant part and its coefficients on the future powers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AIR_LAGS = 3
POWER_LAGS = 3
FILTER_TAU_H = (6.0, 24.0)
RIDGE = 1e-6
"""Relative Tikhonov weight (times the mean squared regressor): keeps collinear lags from blowing up."""


def filter_alphas(tau_h: tuple[float, ...] = FILTER_TAU_H) -> np.ndarray:
    """Per-quarter weight of the new sample in each first-order filter."""
    return 1.0 - np.exp(-0.25 / np.asarray(tau_h, dtype=float))


def filtered(power_kw: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """(n, m) the powers low-pass filtered, F_k = F_{k-1} + alpha (P_k - F_{k-1}), F_{-1} = P_0."""
    p = np.asarray(power_kw, dtype=float)
    out = np.empty((p.size, alphas.size))
    f = np.full(alphas.size, p[0] if p.size else 0.0)
    for k, pk in enumerate(p):
        f = f + alphas * (pk - f)
        out[k] = f
    return out


@dataclass(frozen=True)
class Weather:
    """The exogenous inputs on the quarter-hour grid (rows of plant_sim.data.InputSeries)."""

    outdoor_c: np.ndarray
    solar_w_m2: np.ndarray   # (n, 4)
    wind_m_s: np.ndarray


def _regressors(y: np.ndarray, p: np.ndarray, f: np.ndarray, t: np.ndarray, g: np.ndarray, w: np.ndarray,
                hour: np.ndarray, na: int, nb: int) -> np.ndarray:
    """Rows phi_k for k = lag..n-1 (the regressors of y_{k+1}); all arrays indexed by quarter k."""
    n = y.size
    ks = np.arange(max(na, nb) - 1, n)
    cols = [y[ks - i] for i in range(na)] + [p[ks - j] for j in range(nb)]
    cols += [f[ks, m] for m in range(f.shape[1])]
    cols += [t[ks]] + [g[ks, i] for i in range(g.shape[1])] + [w[ks] * (y[ks] - t[ks])]
    dummies = (hour[ks, None] == np.arange(24)[None, :]).astype(float)
    return np.column_stack(cols + [dummies[:, h] for h in range(24)])


class ArxModel:
    """Least-squares ARX model of the mean air temperature (see the module doc), in scikit-learn's style:
    `fit(...)` returns self, then `predict_affine(...)`."""

    def __init__(self, air_lags: int = AIR_LAGS, power_lags: int = POWER_LAGS, ridge: float = RIDGE,
                 tau_h: tuple[float, ...] = FILTER_TAU_H):
        if air_lags < 1 or power_lags < 1:
            raise ValueError("ArxModel: air_lags and power_lags must be >= 1")
        self.air_lags, self.power_lags = int(air_lags), int(power_lags)
        self.ridge = float(ridge)
        self.alphas = filter_alphas(tau_h)
        self.coef_: np.ndarray | None = None
        self.rmse_c_: float | None = None

    def fit(self, air_c: np.ndarray, power_kw: np.ndarray, weather: Weather, hour: np.ndarray,
            segment: np.ndarray | None = None) -> ArxModel:
        """Fit on consecutive quarters k: `air_c` (n + 1,) the mean air at each quarter's start and the last
        one's end, `power_kw` (n,), `weather` rows and `hour` (n,) of the same quarters. `segment` (n,)
        numbers runs of consecutive quarters (default: one run); no row straddles two."""
        y = np.asarray(air_c, dtype=float)
        p = np.asarray(power_kw, dtype=float)
        n = p.size
        if y.size != n + 1:
            raise ValueError(f"air_c needs {n + 1} values for {n} quarters, got {y.size}")
        seg = np.zeros(n, dtype=int) if segment is None else np.asarray(segment)
        rows, target = [], []
        for s in np.unique(seg):
            idx = np.flatnonzero(seg == s)
            if idx.size < max(self.air_lags, self.power_lags) + 1:
                continue
            f = filtered(p[idx], self.alphas)
            yy = y[np.r_[idx, idx[-1] + 1]]
            phi = _regressors(yy[:-1], p[idx], f, np.asarray(weather.outdoor_c)[idx],
                              np.asarray(weather.solar_w_m2)[idx], np.asarray(weather.wind_m_s)[idx],
                              np.asarray(hour)[idx], self.air_lags, self.power_lags)
            rows.append(phi)
            target.append(yy[max(self.air_lags, self.power_lags):])
        if not rows:
            raise ValueError("ARX fit: too few consecutive quarters")
        a = np.vstack(rows)
        b = np.concatenate(target)
        scale = np.sqrt(np.mean(a ** 2, axis=0)) + 1e-12
        an = a / scale
        lam = self.ridge * a.shape[0]
        coef = np.linalg.solve(an.T @ an + lam * np.eye(an.shape[1]), an.T @ b) / scale
        self.coef_ = coef
        self.rmse_c_ = float(np.sqrt(np.mean((a @ coef - b) ** 2)))
        return self

    def predict_affine(self, air_hist_c: np.ndarray, power_hist_kw: np.ndarray, filt_kw: np.ndarray,
                       weather: Weather, hour: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Air temperature at the end of each of the next n quarters, T = free + gain @ P.

        `air_hist_c`: the last `air_lags` measured means, newest last (the newest is now); `power_hist_kw`:
        the last `power_lags` - 1 quarters' powers, newest last; `filt_kw`: the filters' values after the
        last quarter; `weather`, `hour`: the n coming quarters. Returns (free (n,), gain (n, n))."""
        if self.coef_ is None:
            raise RuntimeError("ArxModel: predict before fit")
        c = self.coef_
        n = len(hour)
        na, nb, nf = self.air_lags, self.power_lags, self.alphas.size
        a_air, b_pow, c_f = c[:na], c[na:na + nb], c[na + nb:na + nb + nf]
        d_t = c[na + nb + nf]
        e_g = c[na + nb + nf + 1:na + nb + nf + 5]
        f_w = c[na + nb + nf + 5]
        g_h = c[na + nb + nf + 6:]
        t = np.asarray(weather.outdoor_c, dtype=float)
        g = np.asarray(weather.solar_w_m2, dtype=float)
        w = np.asarray(weather.wind_m_s, dtype=float)
        # each quantity as a vector (n + 1,): [constant, coefficient on P_0 .. P_{n-1}]
        unit = np.eye(n + 1)
        ys = [unit[0] * v for v in np.asarray(air_hist_c, dtype=float)[-na:]]       # oldest .. newest
        ps = [unit[0] * v for v in np.asarray(power_hist_kw, dtype=float)[-(nb - 1):]] if nb > 1 else []
        fs = [unit[0] * v for v in np.asarray(filt_kw, dtype=float)]
        out = np.empty((n, n + 1))
        for k in range(n):
            pk = unit[k + 1]
            ps = (ps + [pk])[-nb:]
            fs = [fm + al * (pk - fm) for fm, al in zip(fs, self.alphas)]
            y_next = sum(a_air[i] * ys[-1 - i] for i in range(na)) + sum(b_pow[j] * ps[-1 - j] for j in range(nb))
            y_next = y_next + sum(c_f[m] * fs[m] for m in range(nf)) + f_w * w[k] * (ys[-1] - unit[0] * t[k])
            y_next = y_next + unit[0] * (d_t * t[k] + e_g @ g[k] + g_h[int(hour[k]) % 24])
            ys = (ys + [y_next])[-na:]
            out[k] = y_next
        return out[:, 0], out[:, 1:]
