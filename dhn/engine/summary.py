"""Daily metrics and the run folder files (summary.json, daily.csv, tuples.npz, timeseries.npz).

Files are written to temporary names and renamed into place, so a run folder never holds a
half-written file.
"""
from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from dhn.aggregator.controllers import QUARTERS_PER_DAY
from dhn.aggregator.costs import arbitrage_lower_bound_eur, metric_m, quarter_cost_eur
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C
from dhn.plant_sim.world import Information

DAILY_KEYS = ("day", "date", "heat_mwh", "cost_eur", "peak_kw", "baseline_cost_eur", "baseline_peak_kw",
              "baseline_comfort_violation_kh", "mpc_cost_eur", "rule_cost_eur", "lmpc_cost_eur", "bound_cost_eur",
              "bound_peak_kw", "tracking_rmse_kw", "lower_bound_eur", "metric_M",
              "mean_outdoor_c", "pipe_loss_mwh", "comfort_violation_kh", "min_air_c", "max_air_c")

TRUE_STATE_ARMS = ("mpc", "bound")
"""The declared yardsticks: they read the plant's true states and the true weather (perfect forecasts); every other
arm sees the sensors, the run's forecasts and the published prices (aggregator.logic)."""


def information_table(info: Information, names: list[str], bound: bool) -> dict:
    """summary.json's "information": per arm of the run (and "bound" when the run has one) its forecasts,
    the states it reads ("measured" or "true"), the sensor noise in what it reads (K) and the internal gains."""
    arms = list(names) + (["bound"] if bound else [])
    return {name: info.arm_entry("true" if name in TRUE_STATE_ARMS else "measured") for name in arms}


def _day(a: np.ndarray, d: int) -> np.ndarray:
    return a[d * QUARTERS_PER_DAY:(d + 1) * QUARTERS_PER_DAY]


def day_cost_eur(arm, lam: np.ndarray, d: int) -> float:
    return float(np.sum(quarter_cost_eur(_day(arm.chp_kw, d), _day(lam, d))))


def tracking_rmse_kw(arm, d: int, band_c: tuple[float, float] = (COMFORT_MIN_C, COMFORT_MAX_C)) -> float | None:
    """RMSE of the 15-min mean CHP power against the setpoint over in-band quarters of day d."""
    sp = _day(arm.setpoint_kw, d)
    if np.all(np.isnan(sp)):
        return None
    ok = (~np.isnan(sp)) & (_day(arm.mean_air_c, d) >= band_c[0]) & (_day(arm.mean_air_c, d) <= band_c[1])
    if not ok.any():
        return None
    e = _day(arm.chp_kw, d)[ok] - sp[ok]
    return float(np.sqrt(np.mean(e ** 2)))


def daily_rows(main, start: dt.date, days: int, lam: np.ndarray, outdoor_c: np.ndarray,
               baseline=None, mpc=None, p_max_kw: float = 1100.0,
               band_c: tuple[float, float] = (COMFORT_MIN_C, COMFORT_MAX_C)) -> list[dict]:
    # rule_cost_eur, lmpc_cost_eur, bound_cost_eur and bound_peak_kw are filled by engine.yardsticks
    """One dict per day with the DAILY_KEYS of docs/INTERFACES.md."""
    rows = []
    for d in range(days):
        cost = day_cost_eur(main, lam, d)
        row = {
            "day": d, "date": (start + dt.timedelta(days=d)).isoformat(),
            "heat_mwh": float(_day(main.heat_kwh, d).sum() / 1000.0),
            "cost_eur": cost,
            "peak_kw": float(_day(main.chp_kw, d).max()),
            "baseline_cost_eur": None, "baseline_peak_kw": None, "baseline_comfort_violation_kh": None,
            "mpc_cost_eur": None, "rule_cost_eur": None, "lmpc_cost_eur": None, "bound_cost_eur": None,
            "bound_peak_kw": None,
            "tracking_rmse_kw": tracking_rmse_kw(main, d, band_c),
            "lower_bound_eur": None, "metric_M": None,
            "mean_outdoor_c": float(_day(outdoor_c, d).mean()),
            "pipe_loss_mwh": float(_day(main.pipe_loss_kwh, d).sum() / 1000.0),
            "comfort_violation_kh": float(_day(main.violation_kh, d).sum()),
            "min_air_c": float(_day(main.min_air_c, d).min()),
            "max_air_c": float(_day(main.max_air_c, d).max()),
        }
        if baseline is not None:
            b_cost = day_cost_eur(baseline, lam, d)
            b_energy = float(_day(baseline.heat_kwh, d).sum() / 1000.0)
            lb = arbitrage_lower_bound_eur(b_energy, _day(lam, d), p_max_kw)
            row.update(baseline_cost_eur=b_cost, baseline_peak_kw=float(_day(baseline.chp_kw, d).max()),
                       baseline_comfort_violation_kh=float(_day(baseline.violation_kh, d).sum()),
                       lower_bound_eur=lb, metric_M=metric_m(cost, b_cost, lb))
        if mpc is not None:
            row["mpc_cost_eur"] = day_cost_eur(mpc, lam, d)
        rows.append(row)
    return rows


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating,)):
        return _clean(float(v))
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_run(out: Path, summary: dict, arms: dict, tuples: dict | None, extra_npz: dict | None = None) -> None:
    """Write summary.json, daily.csv, timeseries.npz and (a fitted-Q learner's run) tuples.npz into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    summary = _clean(summary)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=DAILY_KEYS, lineterminator="\n")
    w.writeheader()
    for r in summary["daily"]:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in DAILY_KEYS})
    series = {}
    for name, arm in arms.items():
        for k in ("chp_kw", "setpoint_kw", "mean_air_c", "min_air_c", "max_air_c", "violation_kh", "priority"):
            series[f"{name}__{k}"] = getattr(arm, k)
        series[f"{name}__air_c"] = arm.air_c
        if arm.day_states:
            series[f"{name}__day_state"] = np.array(arm.day_states)
    for k, v in (extra_npz or {}).items():
        series[k] = v
    b = io.BytesIO()
    np.savez_compressed(b, **series)
    _atomic_write(out / "timeseries.npz", b.getvalue())
    if tuples is not None:
        b = io.BytesIO()
        np.savez(b, **tuples)
        _atomic_write(out / "tuples.npz", b.getvalue())
    _atomic_write(out / "daily.csv", buf.getvalue().encode())
    _atomic_write(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
