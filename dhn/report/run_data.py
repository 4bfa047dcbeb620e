"""A finished run folder as the report reads it: summary.json's daily rows, the quarter-hour series of
timeseries.npz and the transitions of tuples.npz, with the quantities the figures and the results table
derive from them (daily peaks and costs per arm, tracking errors, comfort violation).

A missing or malformed folder or summary.json is a `ReportInputError` naming it; an unreadable
timeseries.npz or tuples.npz only drops what needs it (a warning in `RunData.warnings`).
"""
from __future__ import annotations

import datetime as dt
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dhn.clock import QUARTER_H, QUARTERS_PER_DAY
from dhn.errors import DhnError
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C
from dhn.records import SummaryFileError, read_summary

MARKET_BOUND = 0.99
"""A cleared priority at or above this counts as the market's upper bound (only must-run bids flow)."""
DAILY_FLOAT_KEYS = ("heat_mwh", "cost_eur", "peak_kw", "baseline_cost_eur", "baseline_peak_kw",
                    "baseline_comfort_violation_kh", "mpc_cost_eur", "tracking_rmse_kw", "lower_bound_eur",
                    "metric_M", "mean_outdoor_c", "pipe_loss_mwh", "comfort_violation_kh", "min_air_c", "max_air_c")


class ReportInputError(DhnError, ValueError):
    """RUN_DIR or its summary.json is missing or malformed; the message names the file."""


def float_or_nan(v) -> float:
    """float(v), NaN for None or anything that is not a number."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


@dataclass
class RunData:
    """Everything the figures need from a run folder, with missing pieces as None."""

    run_dir: Path
    summary: dict
    daily: dict                       # key -> np.ndarray (NaN for null)
    arms: list
    ts: dict = field(default_factory=dict)
    tuples: dict | None = None
    warnings: list = field(default_factory=list)

    # ---------------------------------------------------------------- metadata
    @property
    def objective(self) -> str:
        return str(self.summary.get("objective", ""))

    @property
    def controller(self) -> str:
        return str(self.summary.get("controller", self.arms[-1] if self.arms else ""))

    @property
    def n_days(self) -> int:
        return len(self.daily["day"])

    @property
    def n_quarters(self) -> int:
        for a in self.arms:
            p = self.series(a, "chp_kw")
            if p is not None:
                return len(p)
        return self.n_days * QUARTERS_PER_DAY

    @property
    def start_date(self) -> dt.date:
        try:
            return dt.date.fromisoformat(str(self.summary.get("start")))
        except ValueError:
            try:
                return dt.date.fromisoformat(str(self.summary["daily"][0]["date"]))
            except (KeyError, IndexError, TypeError, ValueError):
                return dt.date(2000, 1, 1)

    @property
    def start_dt(self) -> dt.datetime:
        d = self.start_date
        return dt.datetime(d.year, d.month, d.day)

    def date_of(self, day: int) -> str:
        return (self.start_date + dt.timedelta(days=int(day))).isoformat()

    @property
    def buildings(self) -> int | None:
        b = self.summary.get("buildings")
        if isinstance(b, int) and b > 0:
            return b
        for a in self.arms:
            air = self.series(a, "air_c")
            if air is not None and air.ndim == 2:
                return air.shape[1]
        return None

    @property
    def p_max_kw(self) -> float:
        net = self.summary.get("network")
        if isinstance(net, dict) and float_or_nan(net.get("chp_max_kw")) > 0:
            return float(net["chp_max_kw"])
        return 1100.0

    @property
    def band(self) -> tuple[float, float]:
        """The run's comfort band (summary "band_c", `--band`), else the paper's."""
        b = self.summary.get("band_c")
        return (float(b[0]), float(b[1])) if b else (COMFORT_MIN_C, COMFORT_MAX_C)

    @property
    def label(self) -> str:
        b = self.buildings
        return (f"{self.controller}/{self.objective}, {self.n_days} day{'s' if self.n_days != 1 else ''} from "
                f"{self.start_date.isoformat()}" + (f", {b} buildings" if b else ""))

    # ---------------------------------------------------------------- series
    def series(self, arm: str, key: str):
        return self.ts.get(f"{arm}__{key}")

    def extra(self, key: str):
        return self.ts.get(key)

    def daily_mean_power_kw(self, arm: str):
        """Daily energy / 24 h of `arm` (the flat peak bound), kW; None without its power series."""
        p = self.series(arm, "chp_kw")
        if p is None:
            return None
        n = len(p) // QUARTERS_PER_DAY
        if n == 0:
            return None
        return np.nanmean(p[:n * QUARTERS_PER_DAY].reshape(n, QUARTERS_PER_DAY), axis=1)

    def daily_peak_kw(self, arm: str):
        p = self.series(arm, "chp_kw")
        if p is not None and len(p) >= QUARTERS_PER_DAY:
            n = len(p) // QUARTERS_PER_DAY
            return np.nanmax(p[:n * QUARTERS_PER_DAY].reshape(n, QUARTERS_PER_DAY), axis=1)
        if arm == self.main_arm:
            return self.daily["peak_kw"]
        if arm == "default":
            return self.daily["baseline_peak_kw"]
        return None

    def daily_cost_eur(self, arm: str):
        if arm == self.main_arm:
            return self.daily["cost_eur"]
        if arm == "default" and np.any(np.isfinite(self.daily["baseline_cost_eur"])):
            return self.daily["baseline_cost_eur"]
        if arm == "mpc" and np.any(np.isfinite(self.daily["mpc_cost_eur"])):
            return self.daily["mpc_cost_eur"]
        p, lam = self.series(arm, "chp_kw"), self.extra("lambda_eur_mwh")
        if p is None or lam is None or len(lam) < len(p):
            return None
        n = len(p) // QUARTERS_PER_DAY
        nq = n * QUARTERS_PER_DAY
        return np.sum((p[:nq] / 1000.0 * lam[:nq] * QUARTER_H).reshape(n, QUARTERS_PER_DAY), axis=1)

    @property
    def main_arm(self) -> str:
        return self.arms[-1] if self.arms else self.controller

    @property
    def compared(self) -> bool:
        """A run of a controller measured against the default (and the other yardstick arms) in the same run."""
        return self.main_arm != "default" and "default" in self.arms

    def has_setpoints(self, arm: str) -> bool:
        sp = self.series(arm, "setpoint_kw")
        return sp is not None and bool(np.any(np.isfinite(sp)))

    def tracking_rmse_kw(self, arm: str, n_quarters: int | None = None):
        """RMSE of the CHP power against the setpoint over quarters whose mean air is in the band."""
        sp, p, m = self.series(arm, "setpoint_kw"), self.series(arm, "chp_kw"), self.series(arm, "mean_air_c")
        if sp is None or p is None or m is None:
            if arm == self.main_arm:
                r = self.daily["tracking_rmse_kw"]
                r = r[np.isfinite(r)]
                return float(np.sqrt(np.mean(r ** 2))) if r.size else None
            return None
        n = len(p) if n_quarters is None else min(n_quarters, len(p))
        sp, p, m = sp[:n], p[:n], m[:n]
        ok = _tracked_in_band(sp, p, m, self.band)
        if not ok.any():
            return None
        return float(np.sqrt(np.mean((p[ok] - sp[ok]) ** 2)))

    def tracking_split(self, arm: str) -> dict | None:
        """The in-band quarters split by the market's state at the quarter's end: cleared priority strictly
        inside (0, MARKET_BOUND) (every building could still take or shed flow), or at a bound (0: every
        flexible building already open; >= MARKET_BOUND: only must-run buildings below the band drawing),
        where a request outside what the bids offer cannot be met. {name: (quarters, RMSE kW)}."""
        sp, p, m = self.series(arm, "setpoint_kw"), self.series(arm, "chp_kw"), self.series(arm, "mean_air_c")
        pr = self.series(arm, "priority")
        if sp is None or p is None or m is None or pr is None:
            return None
        ok = _tracked_in_band(sp, p, m, self.band) & np.isfinite(pr)
        free = ok & (pr > 0.0) & (pr < MARKET_BOUND)
        out = {}
        for name, sel in (("market inside its range", free), ("market at a bound", ok & ~free)):
            n = int(sel.sum())
            out[name] = (n, float(np.sqrt(np.mean((p[sel] - sp[sel]) ** 2))) if n else None)
        return out

    def violation_per_building_day(self, arm: str):
        """Comfort violation, K·h per building per day."""
        v = self.series(arm, "violation_kh")
        if v is not None:
            total, days = float(np.nansum(v)), len(v) / QUARTERS_PER_DAY
        elif arm == self.main_arm:
            total, days = float(np.nansum(self.daily["comfort_violation_kh"])), self.n_days
        elif arm == "default" and np.any(np.isfinite(self.daily["baseline_comfort_violation_kh"])):
            total, days = float(np.nansum(self.daily["baseline_comfort_violation_kh"])), self.n_days
        else:
            return None
        b = self.buildings
        if not b or not days:
            return None
        return total / b / days

    def peak_reduction(self, last: int = 30, first: int | None = None):
        """Mean daily-peak reduction of the main arm vs default, %, over the last `last` days
        (or the first `first` days)."""
        pm, pb = self.daily_peak_kw(self.main_arm), self.daily_peak_kw("default")
        if pm is None or pb is None or self.main_arm == "default":
            return None
        n = min(len(pm), len(pb))
        sl = slice(0, min(first, n)) if first is not None else slice(max(0, n - last), n)
        a, b = pm[sl], pb[sl]
        ok = np.isfinite(a) & np.isfinite(b)
        if not ok.any() or np.sum(b[ok]) <= 0:
            return None
        return float(100.0 * (1.0 - np.mean(a[ok]) / np.mean(b[ok])))


# ---------------------------------------------------------------------------- loading
def _tracked_in_band(sp, p, m, band=(COMFORT_MIN_C, COMFORT_MAX_C)):
    """Quarters with a setpoint and a power reading whose mean air temperature is inside the band."""
    return np.isfinite(sp) & np.isfinite(p) & (m >= band[0]) & (m <= band[1])


def load_run(run_dir: Path) -> RunData:
    """Read RUN_DIR (summary.json required, timeseries.npz and tuples.npz optional); ReportInputError when
    the folder or summary.json is missing or malformed."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportInputError(f"{run_dir}: no such run folder")
    sp = run_dir / "summary.json"
    try:
        summary = read_summary(run_dir)
    except SummaryFileError as e:
        raise ReportInputError(str(e)) from None
    rows = summary.get("daily")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise ReportInputError(f"{sp}: field 'daily' must be a non-empty list of objects")
    if summary.get("objective") not in ("arbitrage", "peak"):
        raise ReportInputError(f"{sp}: field 'objective' must be 'arbitrage' or 'peak', "
                               f"got {summary.get('objective')!r}")
    daily = {"day": np.array([int(r["day"]) if isinstance(r.get("day"), int) else i for i, r in enumerate(rows)])}
    for k in DAILY_FLOAT_KEYS:
        daily[k] = np.array([float_or_nan(r.get(k)) for r in rows], float)
    warnings = []
    ts: dict = {}
    tp = run_dir / "timeseries.npz"
    if tp.is_file():
        try:
            with np.load(tp, allow_pickle=False) as z:
                ts = {k: np.asarray(z[k], dtype=float) for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            warnings.append(f"{tp}: unreadable ({e}); figures that need it are skipped")
            ts = {}
    else:
        warnings.append(f"{tp}: missing; figures that need the quarter-hour series are skipped")
    arms = summary.get("arms")
    if not (isinstance(arms, list) and arms and all(isinstance(a, str) for a in arms)):
        arms = sorted({k.split("__", 1)[0] for k in ts if "__" in k}, key=lambda a: ("default", "mpc").index(a)
                      if a in ("default", "mpc") else 9)
        if not arms:
            c = summary.get("controller")
            arms = (["default", c] if c not in ("default", "rule", "random") else [c]) if isinstance(c, str) else []
    tuples = None
    up = run_dir / "tuples.npz"
    if up.is_file():
        try:
            with np.load(up, allow_pickle=False) as z:
                tuples = {k: np.asarray(z[k]) for k in z.files}
            for k in ("x", "u", "c", "x_next"):
                if k not in tuples:
                    raise ValueError(f"no array {k!r}")
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            warnings.append(f"{up}: unreadable ({e}); the policy map is skipped")
            tuples = None
    return RunData(run_dir=run_dir, summary=summary, daily=daily, arms=list(arms), ts=ts, tuples=tuples,
                   warnings=warnings)
