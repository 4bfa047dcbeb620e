"""The physical yardsticks of a compared run (fqi, lmpc or a user's controller), around the arms `dhn simulate` ran.

- the per-building perfect-foresight bound (dhn.aggregator.bound) from the default run's midnight states:
  the least cost at each arm's own comfort, or the least daily peak;
- each arm's share of the bound's saving at that arm's own comfort, and its comfort, over the share
  window (days 40-80, or the whole run when it is shorter), and the days it takes to learn its share;
- the replay check: the bound's per-building heat schedule driven through the real plant.
"""
from __future__ import annotations

import logging

import numpy as np

from dhn.aggregator.bound import (
    PEAK_TOL_KW,
    SHARE_WINDOW_DAYS,
    BoundResult,
    MidnightStates,
    arbitrage_bound,
    least_loss_kw,
    peak_bound_days,
    share_window,
)
from dhn.aggregator.costs import metric_m, quarter_cost_eur
from dhn.clock import QUARTER_H, QUARTER_S, QUARTERS_PER_DAY
from dhn.engine.config import compared

__all__ = ["SHARE_WINDOW_DAYS", "MidnightStates", "arbitrage_bound", "arbitrage_shares", "arm_comfort_kh",
           "days_to_learn", "least_loss_kw", "peak_bound_days", "replay_schedule", "run_yardsticks", "share_window"]

log = logging.getLogger(__name__)


def _per_day(a: np.ndarray, days: int) -> np.ndarray:
    return np.asarray(a[:days * QUARTERS_PER_DAY], float).reshape(days, QUARTERS_PER_DAY).sum(axis=1)


def _day_quarters(d: int) -> slice:
    """The quarters of day d of the run."""
    return slice(d * QUARTERS_PER_DAY, (d + 1) * QUARTERS_PER_DAY)


def arm_comfort_kh(arm, days: int) -> np.ndarray:
    """K h outside the band summed over buildings, per day."""
    return _per_day(arm.violation_kh, days)


def arbitrage_shares(arms: dict, bound: BoundResult, lam: np.ndarray, days: int, n_buildings: int) -> dict:
    """Per arm over the share window: cost, saving against the default, the comfort-matched bound's cost and
    the share of its saving, M-free comfort (K h per building-day), hottest and coldest air."""
    w = share_window(days)
    n_days = w.stop - w.start
    sl = slice(w.start * QUARTERS_PER_DAY, w.stop * QUARTERS_PER_DAY)
    base = float(_per_day(quarter_cost_eur(arms["default"].chp_kw, lam), days)[w].sum())
    out = {}
    for name, arm in arms.items():
        cost = float(_per_day(quarter_cost_eur(arm.chp_kw, lam), days)[w].sum())
        kh = float(arm_comfort_kh(arm, days)[w].sum())
        matched = bound.matched_cost_eur(kh, w)
        out[name] = {"cost_eur": cost, "saving_eur": base - cost, "kh": kh,
                     "pipe_loss_mwh": float(np.sum(arm.pipe_loss_kwh[sl])) / 1000.0,
                     "kh_per_building_day": kh / (n_buildings * n_days),
                     "matched_bound_cost_eur": matched,
                     "share": (base - cost) / (base - matched) if base - matched > 1e-9 else None,
                     "min_air_c": float(np.nanmin(arm.min_air_c[sl])), "max_air_c": float(np.nanmax(arm.max_air_c[sl]))}
    strict_cost = float(bound.day_cost_eur()[w].sum())
    strict_kh = float(bound.day_kh()[w].sum())
    out["bound"] = {"cost_eur": strict_cost, "saving_eur": base - strict_cost, "kh": strict_kh,
                    "pipe_loss_mwh": float(np.sum(bound.loss_kw[sl])) * QUARTER_H / 1000.0,
                    "kh_per_building_day": strict_kh / (n_buildings * n_days),
                    "matched_bound_cost_eur": strict_cost, "share": 1.0 if base - strict_cost > 1e-9 else None}
    return out


def days_to_learn(daily_share, block: int = 10, tol: float = 0.05, final_days: int = 40) -> int | None:
    """First day of the first `block`-day block whose share of the strict bound's saving is within `tol` of the
    final `final_days`' share; `daily_share` = (saving per day, bound's saving per day). None when the run is
    shorter than final_days + block days or no block gets there."""
    sav, bsav = daily_share
    n = len(sav)
    if n < final_days + block:
        return None
    final = sav[-final_days:].sum() / bsav[-final_days:].sum()
    for s in range(0, n - block + 1, block):
        den = bsav[s:s + block].sum()
        if den > 1e-9 and abs(sav[s:s + block].sum() / den - final) <= tol:
            return s
    return None


def replay_schedule(plant, heat_kw: np.ndarray, days: int, progress=None) -> dict:
    """Drive every building's valve to deliver the bound's per-building heat schedule (quarters, buildings) kW
    on the real plant (a delta-sigma valve: open while the heat delivered so far this quarter is behind the
    plan). Returns its CHP power per quarter, comfort K h per quarter, and the heat delivered per building."""
    steps = int(round(QUARTER_S / plant.dt_s))
    nq = days * QUARTERS_PER_DAY
    chp = np.zeros(nq)
    kh = np.zeros(nq)
    delivered = np.zeros(nq)
    lo, hi = plant.band_c
    dt_h = plant.dt_s / 3600.0
    for t in range(nq):
        target_kj = heat_kw[t] * QUARTER_S
        got_kj = np.zeros(plant.b.n)
        e = 0.0
        for j in range(steps):
            behind = got_kj + 0.5 * plant.building_heat_w / 1000.0 * plant.dt_s < target_kj * (j + 1) / steps
            plant.step(behind & (heat_kw[t] > 1e-6))
            got_kj += plant.building_heat_w / 1000.0 * plant.dt_s
            e += plant.chp_kw * dt_h
            a = plant.air_c
            kh[t] += float(np.sum(np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0))) * dt_h
        chp[t] = e / QUARTER_H
        delivered[t] = got_kj.sum() / QUARTER_S
        if progress is not None:
            progress(t + 1)
    return {"chp_kw": chp, "kh": kh, "heat_kw": delivered}


def _fill_arm_rows(cfg, arms: dict, daily: list[dict], lam: np.ndarray) -> None:
    """The daily rows' rule / lmpc cost and (peak runs) rule / mpc peak; the bound's columns set to None."""
    rule, mpc, lmpc = arms.get("rule"), arms.get("mpc"), arms.get("lmpc")
    for d, row in enumerate(daily):
        row.setdefault("rule_cost_eur", None)
        row.setdefault("lmpc_cost_eur", None)
        row.setdefault("bound_cost_eur", None)
        row.setdefault("bound_peak_kw", None)
        sl = _day_quarters(d)
        for key, arm in (("rule_cost_eur", rule), ("lmpc_cost_eur", lmpc)):
            if arm is not None:
                row[key] = float(np.sum(quarter_cost_eur(arm.chp_kw[sl], lam[sl])))
        if cfg.objective == "peak":
            row.setdefault("bound_peak_gap_kw", None)
            if rule is not None:
                row["rule_peak_kw"] = float(np.max(rule.chp_kw[sl]))
        if mpc is not None and cfg.objective == "peak":
            row["mpc_peak_kw"] = float(np.max(mpc.chp_kw[sl]))


def _peak_yardsticks(cfg, plant, inputs, start_row: int, arms: dict, daily: list[dict], midnight: np.ndarray) -> dict:
    """The peak bound of every day (its value, the least peak found, and its gap to the Lagrangian lower bound)
    into the daily rows; the summary's bound_share and bound block ("exact": every day within PEAK_TOL_KW)."""
    days = cfg.days
    w = share_window(days)
    pb = peak_bound_days(plant, inputs, start_row, days, midnight, cfg.band_c, arms["default"],
                         progress=getattr(cfg, "progress", False))
    peaks, gaps = pb.value_kw, pb.gap_kw
    for d, row in enumerate(daily):
        row["bound_peak_kw"] = float(peaks[d])
        row["bound_peak_gap_kw"] = float(gaps[d])
    base = np.array([float(np.max(arms["default"].chp_kw[_day_quarters(d)])) for d in range(days)])
    share = {}
    for name, a in arms.items():
        pk = np.array([float(np.max(a.chp_kw[_day_quarters(d)])) for d in range(days)])
        den = float((base - peaks)[w].sum())
        share[name] = float((base - pk)[w].sum()) / den if den > 1e-9 else None
    return {"bound_share": share,
            "bound": {"objective": "peak", "solve_s": pb.solve_s, "comfort_matched": False,
                      "mean_peak_kw": float(np.nanmean(peaks[w])), "exact": bool(np.max(gaps) <= PEAK_TOL_KW),
                      "max_gap_kw": float(np.max(gaps)), "cg_rounds": int(pb.iterations.sum()),
                      "strict_building_days": int(sum(p.strict_buildings for p in pb.days))}}


def _metric_m_means(table: dict, arms: dict, daily: list[dict], lam: np.ndarray, w: slice) -> None:
    """Each arm's (and the bound's) mean metric M over the share window's days, into `table`."""
    for name, arm in list(arms.items()) + [("bound", None)]:
        ms = []
        for d in range(w.start, w.stop):
            row = daily[d]
            sl = _day_quarters(d)
            c = row["bound_cost_eur"] if arm is None else float(np.sum(quarter_cost_eur(arm.chp_kw[sl], lam[sl])))
            if row["baseline_cost_eur"] is not None and row["lower_bound_eur"] is not None:
                m = metric_m(c, row["baseline_cost_eur"], row["lower_bound_eur"])
                if m is not None:
                    ms.append(m)
        table[name]["metric_M_mean"] = float(np.mean(ms)) if ms else None


def _replay_block(cfg, plant, res: BoundResult, table: dict, lam: np.ndarray, w: slice) -> dict:
    """The bound's schedule replayed on the real plant (the bound block's replay keys): its cost and comfort over
    the share window, how much of the saving survives, and its cost per day."""
    days = cfg.days
    rp = replay_schedule(plant, res.building_heat_kw, days)
    cost = float(_per_day(quarter_cost_eur(rp["chp_kw"], lam), days)[w].sum())
    base = table["default"]["cost_eur"]
    replay = {
        "cost_eur": cost, "kh": float(_per_day(rp["kh"], days)[w].sum()),
        "saving_survives": (base - cost) / (base - table["bound"]["cost_eur"])
        if base - table["bound"]["cost_eur"] > 1e-9 else None,
        "heat_delivered_ratio": float(rp["heat_kw"].sum() / max(res.building_heat_kw.sum(), 1e-9))}
    return {"replay": replay, "replay_daily_cost_eur": _per_day(quarter_cost_eur(rp["chp_kw"], lam), days).tolist()}


def _arbitrage_yardsticks(cfg, scenario, inputs, start_row: int, arms: dict, daily: list[dict], lam: np.ndarray,
                          make_plant, plant) -> dict:
    """The comfort-matched cost bound into the daily rows; the summary's bound_share, days_to_learn and bound
    block (its frontier, the arms' table, and with cfg.bound_replay the replay on the real plant)."""
    days = cfg.days
    w = share_window(days)
    res = arbitrage_bound(plant, inputs, start_row, days, cfg.band_c, lam, arms.values(),
                          matched=getattr(cfg, "bound_matched", True), progress=getattr(cfg, "progress", False),
                          kh_needed=max(float(arm_comfort_kh(a, days)[w].sum()) for a in arms.values()))
    day_cost = res.day_cost_eur()
    for d, row in enumerate(daily):
        row["bound_cost_eur"] = float(day_cost[d])
    table = arbitrage_shares(arms, res, lam, days, scenario.n_buildings)
    _metric_m_means(table, arms, daily, lam, w)
    more: dict = {"bound_share": {k: v["share"] for k, v in table.items() if k != "bound"}}
    base_d = _per_day(quarter_cost_eur(arms["default"].chp_kw, lam), days)
    more["days_to_learn"] = {
        name: days_to_learn((base_d - _per_day(quarter_cost_eur(a.chp_kw, lam), days), base_d - day_cost))
        for name, a in arms.items() if name != "default"}
    more["bound"] = {
        "objective": "arbitrage", "solve_s": res.solve_s, "lp_solves": res.solves,
        "horizon": "day-chained from the plant's initial state; each day's end stored heat credited at the next "
                   "day's mean heat price",
        "infeasible_building_days": res.infeasible,
        "cap_violation_quarters": {str(k): v for k, v in res.cap_violations.items()},
        "cap_held_days": res.capped_days, "cap_rounds": res.cap_iterations, "cap_gap_eur": res.cap_gap_eur,
        "strict_eur_per_kh": res.strict, "arms": table,
        "frontier": [{"mu_eur_per_kh": mu, "kh": kh, "cost_eur": c} for mu, kh, c in res.frontier(w)],
    }
    if getattr(cfg, "bound_replay", False):
        more["bound"].update(_replay_block(cfg, make_plant(cfg, scenario, inputs, start_row), res, table, lam, w))
    return more


def run_yardsticks(cfg, scenario, inputs, start_row: int, arms: dict, controllers: dict, daily: list[dict],
                   lam: np.ndarray, make_plant) -> dict:
    """Fill the daily rows' rule_cost_eur / bound_cost_eur / bound_peak_kw and return the summary's extra
    keys (band_c, heating, bound_share, comfort_kh_per_building_day, the bound's block)."""
    days = cfg.days
    more: dict = {"band_c": [float(cfg.band_c[0]), float(cfg.band_c[1])], "heating": scenario.heating}
    _fill_arm_rows(cfg, arms, daily, lam)
    if not compared(cfg.controller):
        return more
    w = share_window(days)
    n_b = scenario.n_buildings
    more["share_window_days"] = [w.start, w.stop]
    more["comfort_kh_per_building_day"] = {name: float(arm_comfort_kh(a, days)[w].sum()) / (n_b * (w.stop - w.start))
                                           for name, a in arms.items()}
    ctl = controllers.get("default")
    if not getattr(cfg, "bound", True) or not isinstance(ctl, MidnightStates):
        return more
    midnight = np.stack(ctl.states)
    plant = make_plant(cfg, scenario, inputs, start_row)
    if cfg.objective == "peak":
        more.update(_peak_yardsticks(cfg, plant, inputs, start_row, arms, daily, midnight))
    else:
        more.update(_arbitrage_yardsticks(cfg, scenario, inputs, start_row, arms, daily, lam, make_plant, plant))
    return more
