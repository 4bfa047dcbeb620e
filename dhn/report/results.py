"""The report's numbers and text: the results table against the paper's figures, per-arm totals, and
report.md (`write_markdown`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C
from dhn.report.run_data import RunData, float_or_nan


def _fmt(v, spec=".1f", unit="") -> str:
    """`v` formatted with `spec` and `unit`; "n/a" for None or a non-finite float."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}{unit}"



def _pct_saving(cost, base, sel=None):
    """1 - sum(cost) / sum(base) over the days both have (and `sel` selects), %; None when undefined."""
    if cost is None or base is None:
        return None
    n = min(len(cost), len(base))
    c, b = np.asarray(cost[:n], float), np.asarray(base[:n], float)
    ok = np.isfinite(c) & np.isfinite(b)
    if sel is not None:
        ok &= sel[:n]
    if not ok.any() or np.sum(b[ok]) == 0:
        return None
    return float(100.0 * (1.0 - np.sum(c[ok]) / np.sum(b[ok])))


def _mean(a):
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


def results(run: RunData) -> dict:
    """The numbers of the results table (None where they do not apply)."""
    d, n = run.daily, run.n_days
    main = run.main_arm
    compared_run = run.compared
    r = {"days": n, "arms": run.arms}
    m = d["metric_M"]
    r["M_last7"] = _mean(m[-7:]) if compared_run else None
    r["M_40_80"] = _mean(m[(d["day"] >= 40) & (d["day"] < 80)]) if compared_run and n > 40 else None
    cost = {a: run.daily_cost_eur(a) for a in run.arms}
    base = cost.get("default")
    r["cost_saving_pct"] = _pct_saving(cost.get(main), base) if compared_run else None
    r["cost_saving_last7_pct"] = _pct_saving(cost.get(main), base, np.arange(n) >= n - 7) if compared_run else None
    if compared_run and n >= 1:
        # the coldest days in the second half of the run (the policy has learnt something by then)
        half = np.arange(n) >= n // 2
        order = np.argsort(np.where(half, np.nan_to_num(d["mean_outdoor_c"], nan=np.inf), np.inf), kind="stable")
        cold2 = np.zeros(n, bool)
        cold2[order[:min(20, int(half.sum()))]] = True
        r["cost_saving_cold_pct"] = _pct_saving(cost.get(main), base, cold2)
        r["cold_days"] = int(cold2.sum())
    r["mpc_saving_pct"] = _pct_saving(cost.get("mpc"), base) if "mpc" in run.arms else None
    r["peak_red_last30_pct"] = run.peak_reduction(last=30) if compared_run else None
    if compared_run:
        span = 50 if n >= 100 else max(1, n // 2)
        r["peak_span"] = span
        r["peak_red_first_pct"] = run.peak_reduction(first=span)
        r["peak_red_last_pct"] = run.peak_reduction(last=span)
    r["violation"] = {a: run.violation_per_building_day(a) for a in run.arms}
    r["tracking_rmse"] = {a: run.tracking_rmse_kw(a) for a in run.arms if run.has_setpoints(a)
                          or (a == main and np.any(np.isfinite(d["tracking_rmse_kw"])))}
    r["tracking_split"] = {a: run.tracking_split(a) for a in r["tracking_rmse"]}
    r["total_cost"] = {a: (float(np.nansum(c)) if c is not None else None) for a, c in cost.items()}
    r["mean_peak"] = {a: _mean(run.daily_peak_kw(a)) if run.daily_peak_kw(a) is not None else None
                      for a in run.arms}
    return r


def write_markdown(run: RunData, res: dict, figures: list[Path], notes: list[str]) -> str:
    """report.md: the run's header, the results table (`res` from `results`), per-arm totals, the figures
    (paths inside the run folder) and the notes."""
    s = run.summary
    obj = run.objective
    L = [f"# Run report — {run.run_dir.name}", "",
         f"- controller **{run.controller}**, objective **{obj}**, arms: {', '.join(run.arms) or 'n/a'}",
         f"- {run.n_days} day(s) from {run.start_date.isoformat()}, {run.buildings or 'n/a'} buildings, "
         f"seed {s.get('seed', 'n/a')}, mode {s.get('mode', 'n/a')}",
         f"- wall time {_fmt(float_or_nan(s.get('wall_time_s')), '.1f', ' s')}, energy-balance relative error "
         f"{_fmt(float_or_nan(s.get('energy_balance_rel_error')), '.1e')}", ""]
    fit_log = s.get("fit_log")
    if isinstance(fit_log, list) and fit_log:
        fs = [float_or_nan(f.get("fit_s")) for f in fit_log if isinstance(f, dict)]
        L[-1:-1] = [f"- {len(fit_log)} policy fits, {_fmt(_mean(fs), '.2f', ' s')} mean, "
                    f"{_fmt(max(fs) if fs else None, '.2f', ' s')} max"]
    L += ["## Results vs paper", "", "| quantity | this run | paper |", "|---|---|---|"]
    L.append(f"| days simulated | {res['days']} | up to 80 (arbitrage), 100+ (peak shaving) |")
    compared = run.compared
    if not compared:
        L.append(f"| comparison with the default controller | n/a ({run.controller} run: no yardstick arms) | "
                 "the paper compares FQI with the default controller |")
    if obj == "arbitrage" and compared:
        L.append(f"| metric M, mean of last 7 days | {_fmt(res.get('M_last7'), '.2f')} | "
                 "≈ 0.6–0.7 after 40–60 days of learning |")
        L.append(f"| metric M, mean of days 40–79 | "
                 f"{_fmt(res.get('M_40_80'), '.2f') if run.n_days > 40 else 'n/a (run shorter than 41 days)'} | "
                 "≈ 0.6–0.7 (> 65 % of the potential) |")
        L.append(f"| cost saving vs default, whole run | {_fmt(res.get('cost_saving_pct'), '.1f', ' %')} | "
                 "small at first, growing with data |")
        L.append(f"| cost saving vs default, last 7 days | {_fmt(res.get('cost_saving_last7_pct'), '.1f', ' %')} | |")
        if res.get("cold_days"):
            L.append(f"| cost saving, {res['cold_days']} coldest days of the 2nd half (no replay) | "
                     f"{_fmt(res.get('cost_saving_cold_pct'), '.1f', ' %')} | "
                     "≈ 20 % on the 20 coldest days replayed with the final policy |")
        L.append(f"| MPC (perfect foresight) saving vs default | "
                 f"{_fmt(res.get('mpc_saving_pct'), '.1f', ' %') if 'mpc' in run.arms else 'n/a (no mpc arm)'} | "
                 "not reported |")
    if obj == "peak" and compared:
        L.append(f"| daily-peak reduction vs default, last {min(30, run.n_days)} days | "
                 f"{_fmt(res.get('peak_red_last30_pct'), '.1f', ' %')} | clear improvement in the last 50 days |")
        if res.get("peak_span"):
            sp = res["peak_span"]
            L.append(f"| daily-peak reduction, first {sp} days → last {sp} days | "
                     f"{_fmt(res.get('peak_red_first_pct'), '.1f', ' %')} → "
                     f"{_fmt(res.get('peak_red_last_pct'), '.1f', ' %')} | "
                     "limited in the first 50 days, clear in the last 50 |")
    for a, v in res["violation"].items():
        L.append(f"| comfort violation, {a} [K·h per building per day] | {_fmt(v, '.3f')} | "
                 f"band {COMFORT_MIN_C:g}–{COMFORT_MAX_C:g} °C (no number given) |")
    for a, v in res["tracking_rmse"].items():
        L.append(f"| tracking RMSE, {a} (quarters with mean air in band) | {_fmt(v, '.0f', ' kW')} | "
                 "accurate when buildings are on average in the band |")
        for name, (nq, rmse) in (res.get("tracking_split", {}).get(a) or {}).items():
            L.append(f"| tracking RMSE, {a}, in-band quarters with the {name} at the quarter's end "
                     f"({nq} quarters) | {_fmt(rmse, '.1f', ' kW')} | |")
    L += ["", "## Per arm", "", "| arm | total cost [€] | mean daily peak [kW] |", "|---|---|---|"]
    for a in run.arms:
        L.append(f"| {a} | {_fmt(res['total_cost'].get(a), ',.0f')} | {_fmt(res['mean_peak'].get(a), '.0f')} |")
    if obj == "arbitrage":
        L += ["", "Definitions: M = (FQI − default)/(lower bound − default) per day (0: default, 1: the paper's "
              "over-optimistic lower bound); savings are 1 − Σ cost / Σ default cost over the days named; "
              "days are numbered from 0.", ""]
    else:
        L += ["", "Definitions: peak reduction is 1 − mean daily peak / mean default daily peak over the days "
              "named (daily peak: max 15-min mean CHP power); the flat bound is the default controller's daily "
              "energy / 24 h; days are numbered from 0.", ""]
    L += ["## Figures", ""]
    for f in figures:
        rel = f.relative_to(run.run_dir).as_posix()
        L += [f"### {f.stem}", "", f"![{f.stem}]({rel})", ""]
    if not figures:
        L += ["(none applied to this run)", ""]
    if notes:
        L += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(L)
