"""Stochastic day-ahead electricity price model (hourly, EUR/MWh) for the embedded default.

Decomposition of the hourly price of day d, hour h (documented in docs/DATA.md)::

    p[d, h] = level[c(d)] + x[d] + shape[c(d), h] + r[d, h]

* ``c(d)`` = (meteorological season, day type) with day type 0 = working day,
  1 = Saturday/Sunday/Belgian public holiday;
* ``level`` = mean daily-mean price of the class, ``shape`` = mean hourly deviation from
  the daily mean within the class (zero mean over the 24 h);
* ``x`` = daily-mean anomaly, Gaussian AR(1) across days: ``x[d] = phi_d x[d-1] + sigma_d e``;
* ``r`` = intra-day residual, AR(1) over consecutive hours with an hour-of-day innovation
  std and Student-t innovations (``dof``; None = Gaussian), re-centred to zero daily mean
  (as in the fit, where the daily mean is removed before the residual is formed).

Parameters are fitted by ``experiments/fit_price_model.py`` to the 2014 Belgian prices and
stored in ``plant_sim/default_data/price_model.json``. Pure numpy.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

SEASONS: tuple[str, ...] = ("winter", "spring", "summer", "autumn")   # DJF, MAM, JJA, SON
DAY_TYPES: tuple[str, ...] = ("working", "weekend")                  # weekend incl. holidays
HOURS = 24
DEFAULT_JSON = "price_model.json"


@dataclass(frozen=True, eq=False)
class PriceModel:
    """Fitted parameters; arrays indexed [season, day_type(, hour)], prices in EUR/MWh."""
    level: FloatArray          # (4, 2) class mean of the daily-mean price
    shape: FloatArray          # (4, 2, 24) hourly deviation from the daily mean
    daily_phi: float           # AR(1) coefficient of the daily-mean anomaly
    daily_sigma: float         # innovation std of the daily-mean anomaly, EUR/MWh
    hourly_phi: float          # AR(1) coefficient of the hourly residual
    hourly_sigma: FloatArray   # (24,) innovation std of the hourly residual by hour of day
    hourly_dof: float | None   # Student-t degrees of freedom of the innovations, None = Gaussian
    fitted_to: str = ""


def season_of(month: int) -> int:
    """Meteorological season index: 0 winter (DJF), 1 spring, 2 summer, 3 autumn."""
    return (month % 12) // 3


def easter_sunday(year: int) -> dt.date:
    """Gregorian Easter Sunday (anonymous Gregorian / Meeus algorithm)."""
    a, b, c = year % 19, year // 100, year % 100
    d, e = b // 4, b % 4
    g = (8 * b + 13) // 25
    h = (19 * a + b - d - g + 15) % 30
    i, k = c // 4, c % 4
    l_ = (32 + 2 * e + 2 * i - h - k) % 7
    m = (a + 11 * h + 19 * l_) // 433
    month = (h + l_ - 7 * m + 90) // 25
    return dt.date(year, month, (h + l_ - 7 * m + 33 * month + 19) % 32)


def belgian_holidays(year: int) -> frozenset[dt.date]:
    """The ten Belgian legal public holidays of ``year``."""
    easter = easter_sunday(year)
    fixed = [(1, 1), (5, 1), (7, 21), (8, 15), (11, 1), (11, 11), (12, 25)]
    movable = [easter + dt.timedelta(days=k) for k in (1, 39, 50)]  # Easter Mon, Ascension, Whit Mon
    return frozenset([dt.date(year, m, d) for m, d in fixed] + movable)


def day_type(day: dt.date) -> int:
    """1 for Saturday, Sunday or Belgian public holiday, else 0."""
    return int(day.weekday() >= 5 or day in belgian_holidays(day.year))


def day_classes(start: dt.date, n_days: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(season index, day type) of each of the ``n_days`` days from ``start``."""
    days = [start + dt.timedelta(days=k) for k in range(n_days)]
    return (np.array([season_of(d.month) for d in days], dtype=np.int64),
            np.array([day_type(d) for d in days], dtype=np.int64))


def _ar1_fit(x: FloatArray) -> tuple[float, FloatArray]:
    """Least-squares AR(1) coefficient of a zero-mean series and its innovations."""
    phi = float(np.dot(x[1:], x[:-1]) / np.dot(x[:-1], x[:-1]))
    return phi, x[1:] - phi * x[:-1]


def _dof_from_kurtosis(z: FloatArray) -> float | None:
    """Student-t dof matching the sample excess kurtosis (6/(nu-4)); None if not heavy-tailed."""
    zc = z - z.mean()
    excess = float(np.mean(zc**4) / np.mean(zc**2) ** 2 - 3.0)
    if excess <= 0.06:                      # nu > 104: indistinguishable from Gaussian
        return None
    return max(4.0 + 6.0 / excess, 4.5)


def fit(hourly: FloatArray, start: dt.date) -> PriceModel:
    """Fit the model to hourly prices ``hourly`` of shape (n_days, 24), EUR/MWh, from ``start``."""
    p = np.asarray(hourly, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != HOURS or p.shape[0] < 14:
        raise ValueError(f"need hourly prices of shape (n_days >= 14, 24), got {p.shape}")
    season, dtype_ = day_classes(start, p.shape[0])
    daily = p.mean(axis=1)
    level = np.zeros((len(SEASONS), len(DAY_TYPES)))
    shape = np.zeros((len(SEASONS), len(DAY_TYPES), HOURS))
    for s in range(len(SEASONS)):
        for t in range(len(DAY_TYPES)):
            sel = (season == s) & (dtype_ == t)
            if not sel.any():
                raise ValueError(f"no {SEASONS[s]} {DAY_TYPES[t]} day in the fitting data")
            level[s, t] = daily[sel].mean()
            shape[s, t] = (p[sel] - daily[sel, None]).mean(axis=0)
    daily_phi, daily_innov = _ar1_fit(daily - level[season, dtype_])
    resid = (p - daily[:, None] - shape[season, dtype_]).ravel()
    hourly_phi, innov = _ar1_fit(resid)
    hour = np.arange(1, resid.size) % HOURS
    sigma = np.array([innov[hour == h].std() for h in range(HOURS)])
    return PriceModel(level=level, shape=shape, daily_phi=daily_phi,
                      daily_sigma=float(daily_innov.std()), hourly_phi=hourly_phi,
                      hourly_sigma=sigma, hourly_dof=_dof_from_kurtosis(innov / sigma[hour]),
                      fitted_to=f"{p.shape[0]} days of hourly prices from {start.isoformat()}")


def _unit_innovations(rng: np.random.Generator, n: int, dof: float | None) -> FloatArray:
    """``n`` i.i.d. zero-mean unit-variance innovations (Gaussian or scaled Student-t)."""
    if dof is None:
        return rng.standard_normal(n)
    return rng.standard_t(dof, n) * math.sqrt((dof - 2.0) / dof)


def _ar1_path(rng: np.random.Generator, phi: float, sigma: FloatArray,
              dof: float | None) -> FloatArray:
    """AR(1) path with innovation std ``sigma[t]``, started from its stationary spread."""
    e = _unit_innovations(rng, sigma.size, dof) * sigma
    x = np.empty(sigma.size)
    prev = rng.standard_normal() * float(np.sqrt(np.mean(sigma**2) / max(1.0 - phi**2, 1e-6)))
    for t in range(sigma.size):
        prev = phi * prev + e[t]
        x[t] = prev
    return x


def generate(model: PriceModel, start: dt.date, n_days: int, seed: int) -> FloatArray:
    """Synthetic hourly prices (n_days * 24,), EUR/MWh, rounded to 0.01; deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    season, dtype_ = day_classes(start, n_days)
    x = _ar1_path(rng, model.daily_phi, np.full(n_days, model.daily_sigma), None)
    r = _ar1_path(rng, model.hourly_phi, np.tile(model.hourly_sigma, n_days), model.hourly_dof)
    r = r.reshape(n_days, HOURS)
    r -= r.mean(axis=1, keepdims=True)
    p = (model.level[season, dtype_] + x)[:, None] + model.shape[season, dtype_] + r
    return np.round(p.ravel(), 2)


def describe(hourly: FloatArray) -> dict[str, float]:
    """Summary statistics of an hourly price series (length a multiple of 24), EUR/MWh."""
    p = np.asarray(hourly, dtype=np.float64).reshape(-1, HOURS)
    flat = p.ravel()
    d = flat - flat.mean()
    return {
        "mean": float(flat.mean()), "std": float(flat.std()),
        "min": float(flat.min()), "max": float(flat.max()),
        "p01": float(np.percentile(flat, 1)), "p99": float(np.percentile(flat, 99)),
        "daily_mean_std": float(p.mean(axis=1).std()),
        "daily_max_mean": float(p.max(axis=1).mean()), "daily_max_std": float(p.max(axis=1).std()),
        "daily_min_mean": float(p.min(axis=1).mean()),
        "daily_range_mean": float((p.max(axis=1) - p.min(axis=1)).mean()),
        "peak_hour_mode": float(np.bincount(p.argmax(axis=1), minlength=HOURS).argmax()),
        "acf_lag1": float(np.dot(d[1:], d[:-1]) / np.dot(d, d)),
        "acf_lag24": float(np.dot(d[24:], d[:-24]) / np.dot(d, d)),
    }


def to_dict(model: PriceModel) -> dict[str, Any]:
    """JSON-ready dict (floats rounded to 4 decimals)."""
    def r4(a: Any) -> Any:
        return np.round(np.asarray(a, dtype=np.float64), 4).tolist()
    return {
        "model": "p[d,h] = level[c] + x[d] + shape[c,h] + r[d,h]; see plant_sim/price_model.py",
        "units": "EUR/MWh", "fitted_to": model.fitted_to,
        "seasons": list(SEASONS), "day_types": list(DAY_TYPES),
        "level": r4(model.level), "shape": r4(model.shape),
        "daily_ar1": {"phi": round(model.daily_phi, 4), "sigma": round(model.daily_sigma, 4)},
        "hourly_ar1": {"phi": round(model.hourly_phi, 4), "sigma_by_hour": r4(model.hourly_sigma),
                       "student_t_dof": None if model.hourly_dof is None
                       else round(model.hourly_dof, 3)},
    }


def from_dict(d: dict[str, Any]) -> PriceModel:
    """Inverse of :func:`to_dict`; ValueError/KeyError on a malformed dict."""
    level = np.array(d["level"], dtype=np.float64)
    shape = np.array(d["shape"], dtype=np.float64)
    sigma = np.array(d["hourly_ar1"]["sigma_by_hour"], dtype=np.float64)
    if level.shape != (4, 2) or shape.shape != (4, 2, HOURS) or sigma.shape != (HOURS,):
        raise ValueError(f"bad array shapes {level.shape}, {shape.shape}, {sigma.shape}")
    dof = d["hourly_ar1"]["student_t_dof"]
    model = PriceModel(level=level, shape=shape, daily_phi=float(d["daily_ar1"]["phi"]),
                       daily_sigma=float(d["daily_ar1"]["sigma"]),
                       hourly_phi=float(d["hourly_ar1"]["phi"]), hourly_sigma=sigma,
                       hourly_dof=None if dof is None else float(dof),
                       fitted_to=str(d.get("fitted_to", "")))
    values = np.concatenate([level.ravel(), shape.ravel(), sigma,
                             [model.daily_phi, model.daily_sigma, model.hourly_phi]])
    if not np.all(np.isfinite(values)) or abs(model.daily_phi) >= 1 or abs(model.hourly_phi) >= 1:
        raise ValueError("non-finite value or non-stationary AR(1) coefficient")
    if (model.hourly_dof is not None and model.hourly_dof <= 2.0) or np.any(sigma < 0):
        raise ValueError("Student-t dof must be > 2 and standard deviations >= 0")
    return model


def _dumps(obj: Any, pad: str = "") -> str:
    """JSON with one line per innermost list of numbers (compact yet readable)."""
    inner = pad + " "
    if isinstance(obj, dict):
        items = [f"{inner}{json.dumps(k)}: {_dumps(v, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and obj and all(isinstance(v, list) for v in obj):
        return "[\n" + ",\n".join(inner + _dumps(v, inner) for v in obj) + "\n" + pad + "]"
    return json.dumps(obj)


def save_json(model: PriceModel, path: Path) -> None:
    """Write the model parameters as compact, human-readable JSON."""
    path.write_text(_dumps(to_dict(model)) + "\n", encoding="utf-8")


def default_json_text() -> str:
    """Text of the packaged ``plant_sim/default_data/price_model.json``."""
    return (resources.files("dhn.plant_sim") / "default_data" / DEFAULT_JSON).read_text(encoding="utf-8")
