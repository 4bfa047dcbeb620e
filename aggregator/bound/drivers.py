"""The bound over a run: every day chained, strict and at each comfort price, the frontier, and the peak bound.

Horizon: one LP per building-day, chained: each building-day starts where the building's previous day ended
and credits the heat stored at its end (C_a T_a + C_b T_b + C_h T_h) at the next day's mean heat price, the
price it is bought back at (`solve_bound`). The chained day LPs are feasible plans on the model, so the chain
can only cost more than the whole-run optimum by what its midnight valuation gets wrong; ending each day at
the default's stored heat would hold the bound's storage at the default's level and miss what running colder
saves, "at least the start energy" is infeasible when the weather cools, and a free end drains storage every
day. Each building-day is solved alone first; a day whose sum passes the CHP cap P_max - L_t in some quarter is
solved again with the cap held (solver.capped_day), and what is left of the gap between its plan and the
Lagrangian bound (at most solver.CAP_TOL_EUR) is taken off the day's cost.

Pipe losses: an additive loss L_t per quarter, the least loss any arm of the run measured in that quarter
(`least_loss_kw`; a network that carries its heat in bursts lets its pipes cool in between and loses less than
one that always flows). The CHP power is sum_b Q_b,t + L_t; L_t adds the same cost to every comfort price and
does not move the optimum.

Comfort: a slack e >= 0 per checked instant, lo - e <= T_air <= hi + e; its K h are e x 0.25 h / POINTS. The
strict bound prices them at STRICT_EUR_PER_KH (the least comfort violation the building physically allows,
then the least cost). The comfort-matched bound at a budget B of K h: by weak duality, for every price
mu >= 0, sum_b min(cost_b + mu Kh_b) - mu B is below the least cost at K h <= B, so the solutions on a grid of
mu give a lower envelope, exact at the grid's points; the envelope is also held at or below the grid's own
plans and their mixtures (`matched_cost_eur`). The same grid is the cost-versus-comfort frontier. A run
(`arbitrage_bound`) solves the strict chain over every day and the grid over the share window only.

Peak shaving (`peak_bound_days`): each day's least largest 15-min CHP power, every building on its own model,
each day starting from the default's midnight states (`MidnightStates`) and ending with at least the default's
stored heat, solved by column generation over the buildings' own LPs to a proven gap (peak.peak_day).
`peak_bound_exact_kw` is the coupled LP itself, for small plants and the tests; `peak_bound_kw` is the Lagrangian
lower bound of a few subgradient steps the yardstick used before (looser: the tests compare it).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from dhn.aggregator.bound.model import (
    MU_GRID_EUR_PER_KH,
    STRICT_EUR_PER_KH,
    DayLp,
    condense,
    heat_limit_rows,
    quarter_models,
    stored_heat_weights,
)
from dhn.aggregator.bound.peak import PEAK_MAX_ITER, PEAK_TOL_KW, PeakBound, peak_day
from dhn.aggregator.bound.solver import _DaySolver, _map, capped_day, solve_day
from dhn.aggregator.controllers import DefaultController
from dhn.clock import QUARTER_H, QUARTERS_PER_DAY
from dhn.plant_sim.gains import GainSchedule
from dhn.progress import Progress

SHARE_WINDOW_DAYS = (40, 80)
"""The days over which an arm's share of the bound's saving is measured (the whole run when it is shorter)."""


@dataclass
class BoundResult:
    """Per comfort price mu (EUR per K h; the strict one is the largest): the buildings' summed heat and
    K h outside the band per quarter; the strict per-building schedule; solve statistics."""

    mu_eur_per_kh: list[float]
    heat_kw: dict[float, np.ndarray]           # (quarters,) sum over buildings
    kh: dict[float, np.ndarray]                # (quarters,) K h outside the band summed over buildings
    building_heat_kw: np.ndarray               # (quarters, buildings), strict
    loss_kw: np.ndarray
    lam_eur_mwh: np.ndarray
    solve_s: float
    solves: int = 0
    end_relaxed: int = 0                        # building-days whose end condition had to be dropped
    infeasible: int = 0                         # building-days without any solution (heat left at 0)
    cap_violations: dict[float, int] = field(default_factory=dict)
    midnight_states: np.ndarray | None = None   # (days + 1, 3, buildings) of the strict chain
    capped_days: int = 0                        # days (of every comfort price) solved with the CHP cap held
    cap_iterations: int = 0                     # their column-generation rounds
    cap_gap_eur: float = 0.0                    # their summed gap between plan and Lagrangian bound
    day_gap_eur: dict[float, np.ndarray] = field(default_factory=dict)   # per price, per day: that gap

    def chp_kw(self, mu: float) -> np.ndarray:
        """CHP thermal power of the bound at price mu: the buildings' heat plus the loss, kW."""
        return self.heat_kw[mu] + self.loss_kw

    @property
    def strict(self) -> float:
        return max(self.mu_eur_per_kh)

    def _per_day(self, a: np.ndarray) -> np.ndarray:
        return a[: a.size // QUARTERS_PER_DAY * QUARTERS_PER_DAY].reshape(-1, QUARTERS_PER_DAY).sum(axis=1)

    def day_cost_eur(self, mu: float | None = None) -> np.ndarray:
        """Each day's cost at price mu: its plan's heat and loss priced, less the gap between that plan and
        the Lagrangian bound on the days the CHP cap was held (so the cost is never above the day's optimum)."""
        mu = self.strict if mu is None else mu
        cost = self._per_day(self.chp_kw(mu) / 1000.0 * self.lam_eur_mwh * QUARTER_H)
        gap = self.day_gap_eur.get(mu)
        return cost if gap is None else cost - gap[:cost.size]

    def day_kh(self, mu: float | None = None) -> np.ndarray:
        return self._per_day(self.kh[self.strict if mu is None else mu])

    def frontier(self, days: slice) -> list[tuple[float, float, float]]:
        """(mu, K h, cost EUR) summed over the days `days`, at every comfort price."""
        return [(mu, float(self.day_kh(mu)[days].sum()), float(self.day_cost_eur(mu)[days].sum()))
                for mu in self.mu_eur_per_kh]

    def matched_cost_eur(self, budget_kh: float, days: slice) -> float:
        """The least cost over `days` with at most `budget_kh` K h outside the band, as this bound's
        frontier gives it (matched_cost_eur)."""
        return matched_cost_eur(self.frontier(days), budget_kh)


def matched_cost_eur(frontier, budget_kh: float) -> float:
    """The least cost with at most `budget_kh` K h outside the band, from a frontier of (mu, K h, cost)
    points: max over them of cost(mu) + mu (K h(mu) - budget) (weak duality; exact at grid points), but never
    above the frontier's own plans at that budget (`frontier_plan_cost_eur`).

    The day-chained solves are not exact minimisers of the window's cost + mu K h (each day credits its
    end-of-day storage), so a supporting line can lie above a plan the bound itself found (e.g. a cheap comfort
    price's line above the strict plan, which has fewer K h). A bound is not dearer than its plans.
    A budget below the K h of the frontier's strictest point (the highest comfort price: the strict bound,
    whose K h are those its LP cannot avoid) is held at that point's: an arm that is more comfortable on the
    plant than the strict LP on its own model is compared with the strict bound."""
    frontier = list(frontier)
    strictest_kh = max(frontier)[1]
    budget = max(float(budget_kh), strictest_kh)
    dual = max(cost + mu * (kh - budget) for mu, kh, cost in frontier)
    return min(dual, frontier_plan_cost_eur([(kh, cost) for _, kh, cost in frontier], budget))


def frontier_plan_cost_eur(points, budget_kh: float) -> float:
    """The least cost of a plan the frontier holds within `budget_kh` K h: its (K h, cost) points and their
    mixtures (each building's LP is convex, so a building-wise mixture of two chains is a plan on the model
    whose cost and K h are at most the mixture's); inf if every point has more K h than the budget."""
    best = math.inf
    for kh_a, cost_a in points:
        if kh_a <= budget_kh:
            best = min(best, cost_a)
            for kh_b, cost_b in points:
                if kh_b > budget_kh:
                    w = (budget_kh - kh_a) / (kh_b - kh_a)
                    best = min(best, cost_a + w * (cost_b - cost_a))
    return best


@dataclass
class _ChainStats:
    """What `solve_bound`'s days share: each building's two HiGHS instances (band held hard, band priced),
    the cap's start shares, and the counts of solves, infeasible building-days and capped days."""

    share: np.ndarray                           # (buildings,) design heat shares, summing to 1
    hard: list[_DaySolver]
    soft: list[_DaySolver]
    infeasible: int = 0
    solves: int = 0
    capped: int = 0
    iterations: int = 0                         # column-generation rounds of the capped days
    gap: float = 0.0                            # their summed gap between plan and Lagrangian bound
    last_gap: float = 0.0                       # the last day's gap (0 unless capped)


def solve_bound(bld, inputs, start_row: int, days: int, x0: np.ndarray, band_c: tuple[float, float],
                lam_eur_mwh: np.ndarray, loss_kw: np.ndarray, p_max_kw: float, dt_s: float = 60.0,
                supply_c: float = 70.0, mu_grid: tuple[float, ...] = MU_GRID_EUR_PER_KH,
                strict_eur_per_kh: float = STRICT_EUR_PER_KH, radiant_frac: float = 0.0,
                with_strict: bool = True, progress=None, gains: GainSchedule | None = None) -> BoundResult:
    """The day-chained bound (module doc) of every building, strict and at every comfort price of `mu_grid`.

    x0: (3, buildings) air, envelope and heating temperatures at the start. Each building-day starts where
    the building's previous day ended (at the same comfort price) and credits its stored heat at the end at
    the next day's mean heat price (the price it would be bought back at). A day whose buildings' heat,
    each solved alone, passes the CHP's cap P_max - L_t in some quarter is solved again with the cap held
    (`capped_day`). lam_eur_mwh, loss_kw: (days x 96,). `progress(k)`: the work done, in buildings (of nb).
    `gains`: the plant's internal-gain schedule (plant.gains; None: the repeating profile)."""
    t0 = time.perf_counter()
    nb = bld.n
    nq = days * QUARTERS_PER_DAY
    strict = float(strict_eur_per_kh)
    mus = sorted({float(m) for m in mu_grid if m < strict} | ({strict} if with_strict else set()))
    heat = {m: np.zeros(nq) for m in mus}
    kh = {m: np.zeros(nq) for m in mus}
    gap = {m: np.zeros(days) for m in mus}
    per_b = np.zeros((nq, nb))
    midnight = np.zeros((days + 1, 3, nb))
    lam_all = np.asarray(lam_eur_mwh, float)
    loss_all = np.asarray(loss_kw, float)
    day_mean = lam_all.reshape(days, QUARTERS_PER_DAY).mean(axis=1)
    end_value = np.r_[day_mean[1:], day_mean[-1:]] / 1000.0 / 3.6e6          # EUR per J of stored heat
    qms = [quarter_models(bld, i, inputs, start_row, nq, dt_s, supply_c, radiant_frac=radiant_frac, gains=gains)
           for i in range(nb)]
    wts = [stored_heat_weights(bld, i) for i in range(nb)]
    stats = _ChainStats(share=np.asarray(bld.design_heat_kw, float) / float(np.sum(bld.design_heat_kw)),
                        hard=[_DaySolver() for _ in range(nb)], soft=[_DaySolver() for _ in range(nb)])
    for k, m in enumerate(mus):
        x = np.asarray(x0, float).copy()
        for d in range(days):
            if m == strict:
                midnight[d] = x
            sl = slice(d * QUARTERS_PER_DAY, (d + 1) * QUARTERS_PER_DAY)
            q, k_h, x = _bound_day(qms, wts, x, sl, band_c, lam_all[sl], m, m == strict, end_value[d],
                                   p_max_kw - loss_all[sl], stats)
            gap[m][d] = stats.last_gap
            heat[m][sl] = q.sum(axis=0)
            kh[m][sl] = k_h.sum(axis=0)
            if m == strict:
                per_b[sl] = q.T
            if progress is not None:
                progress(nb * (k * days + d + 1) / (len(mus) * days))
        if m == strict:
            midnight[days] = x
    res = BoundResult(mus, heat, kh, per_b, loss_all, lam_all, solve_s=time.perf_counter() - t0,
                      solves=stats.solves, end_relaxed=0, infeasible=stats.infeasible, midnight_states=midnight,
                      capped_days=stats.capped, cap_iterations=stats.iterations, cap_gap_eur=stats.gap,
                      day_gap_eur=gap)
    res.cap_violations = {m: int(np.sum(res.chp_kw(m) > p_max_kw * (1 + 1e-6))) for m in mus}
    return res


def _bound_day(qms, wts, x: np.ndarray, sl: slice, band_c, lam: np.ndarray, mu: float, hard_first: bool,
               end_value: float, cap_kw: np.ndarray, stats: _ChainStats):
    """Every building's day from its states x (3, buildings): each alone (the band held hard first when
    `hard_first`), then with the CHP cap held if their sum passes it. Returns (Q, K h) (buildings, 96) and
    the end states (3, buildings); `stats` counts solves, infeasible building-days and capped days."""
    nb = len(qms)
    stats.last_gap = 0.0
    dls = [condense(qms[i], sl.start, QUARTERS_PER_DAY, x[:, i]) for i in range(nb)]
    q = np.zeros((nb, QUARTERS_PER_DAY))
    k_h = np.zeros((nb, QUARTERS_PER_DAY))
    x_end = np.zeros_like(x)
    loaded = [False] * nb

    def alone(i: int):
        """(building i's day alone or None, its LP solves); each building keeps its own two HiGHS instances
        (band held hard, band priced), whose bases carry to its next day."""
        out = solve_day(dls[i], band_c, lam, None, wts[i], None, end_value, stats.hard[i]) if hard_first else None
        if out is not None:
            return out, 1
        loaded[i] = True
        return solve_day(dls[i], band_c, lam, mu, wts[i], None, end_value, stats.soft[i]), 1 + int(hard_first)

    first = []
    for i, (out, n_solves) in enumerate(_map(alone, range(nb))):
        stats.solves += n_solves
        if out is None:
            stats.infeasible += 1
            x_end[:, i] = dls[i].e_free
            first.append(None)
            continue
        q[i], k_h[i], x_end[:, i] = out
        first.append(q[i].copy())
    if np.all(q.sum(axis=0) <= cap_kw + 1e-6 * max(float(np.max(cap_kw)), 1.0)):
        return q, k_h, x_end
    q, k_h, x_end, res = capped_day(dls, band_c, lam, mu, wts, end_value, cap_kw, first, stats.share,
                                    solvers=stats.soft, loaded=loaded)
    stats.solves += (res.iterations + 2) * nb     # the loads, the start prices, the rounds
    stats.capped += 1
    stats.iterations += res.iterations
    stats.last_gap = max(res.upper - res.lower, 0.0)
    stats.gap += stats.last_gap
    return q, k_h, x_end


def peak_bound_exact_kw(bld, inputs, row0: int, x0: np.ndarray, band_c: tuple[float, float], loss_kw: np.ndarray,
                        p_max_kw: float, dt_s: float = 60.0, supply_c: float = 70.0,
                        n_quarters: int = QUARTERS_PER_DAY, strict_eur_per_kh: float = STRICT_EUR_PER_KH,
                        end_weights_min: tuple | None = None,
                        gains: GainSchedule | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """The least largest 15-min CHP power of the n_quarters from row0, from the states x0 (3, buildings),
    every building on its own model (module doc), exactly: one LP over all buildings (small plants; the
    run's yardstick is its column generation `peak.peak_day`), min z + the strict price
    x K h outside the band + a tiny energy price (no heat wasted under the peak), sum_b Q_b,t + L_t <= z
    <= P_max. `end_weights_min`: (weights (3, buildings), minimum stored heat (buildings,) J) at the end.
    Returns (peak kW, end states (3, buildings), building heat (quarters, buildings) kW); nan when infeasible.
    `gains`: the plant's internal-gain schedule (plant.gains; None: the repeating profile)."""
    nb = bld.n
    R = n_quarters
    days = [condense(quarter_models(bld, i, inputs, row0, R, dt_s, supply_c, gains=gains), 0, R, x0[:, i])
            for i in range(nb)]
    P = days[0].points
    m = R * P
    lo, hi = band_c
    nv = R + m
    blocks, rhs = [], []
    for i, d in enumerate(days):
        lim_a, lim_b = heat_limit_rows(d)
        rows = [np.hstack([d.t_gain, -np.eye(m)]), np.hstack([-d.t_gain, -np.eye(m)]),
                np.hstack([lim_a, np.zeros((R, m))])]
        r = [hi - d.t_free, d.t_free - lo, lim_b]
        if end_weights_min is not None:
            w, e_min = end_weights_min[0][:, i], end_weights_min[1][i]
            rows.append(np.hstack([-(w @ d.e_gain)[None, :], np.zeros((1, m))]))
            r.append(np.array([w @ d.e_free - e_min]))
        blocks.append(sp.csr_matrix(np.vstack(rows)))
        rhs.append(np.concatenate(r))
    n = nb * nv + 1
    a_blk = sp.block_diag(blocks, format="csr")
    a_blk = sp.hstack([a_blk, sp.csr_matrix((a_blk.shape[0], 1))], format="csr")
    cols = (np.arange(nb)[:, None] * nv + np.arange(R)[None, :]).ravel()
    rows = np.tile(np.arange(R), nb)
    peak = sp.csr_matrix((np.r_[np.ones(nb * R), -np.ones(R)],
                          (np.r_[rows, np.arange(R)], np.r_[cols, np.full(R, n - 1)])),
                         shape=(R, n))
    c = np.zeros(n)
    for i in range(nb):
        c[i * nv:i * nv + R] = 1e-4
        c[i * nv + R:(i + 1) * nv] = strict_eur_per_kh * QUARTER_H / P
    c[-1] = 1.0
    bounds = np.zeros((n, 2))
    bounds[:, 1] = np.inf
    bounds[-1, 1] = p_max_kw
    res = linprog(c, A_ub=sp.vstack([a_blk, peak], format="csr"),
                  b_ub=np.concatenate(rhs + [-np.asarray(loss_kw[:R], float)]), bounds=bounds, method="highs")
    if res.status != 0:
        return math.nan, x0.copy(), np.full((R, nb), np.nan)
    q = np.stack([res.x[i * nv:i * nv + R] for i in range(nb)], axis=1)
    end = np.stack([d.e_free + d.e_gain @ q[:, i] for i, d in enumerate(days)], axis=1)
    return float(res.x[-1]), end, q


def _project_simplex(v: np.ndarray) -> np.ndarray:
    """Euclidean projection onto {p >= 0, sum p = 1}."""
    u = np.sort(v)[::-1]
    css = np.cumsum(u) - 1.0
    k = np.arange(1, v.size + 1)
    rho = np.nonzero(u - css / k > 0)[0][-1]
    return np.maximum(v - css[rho] / (rho + 1.0), 0.0)


def peak_bound_kw(days_lp: list[DayLp], band_c: tuple[float, float], loss_kw: np.ndarray,
                  end: list[tuple[np.ndarray, float] | None] | None = None, iterations: int = 6
                  ) -> tuple[float, np.ndarray]:
    """A Lagrangian lower bound on the day's least largest 15-min CHP power from a few subgradient steps (not the
    yardstick, which solves the day to a proven gap: `peak.peak_day`).

    By duality, for every weight vector pi over the quarters (pi >= 0, sum 1),
    sum_b min_Q pi.Q_b + pi.L <= min max_t (sum_b Q_b,t + L_t); with pi uniform this is the day's least
    energy spread flat. A few projected subgradient steps on pi raise it; the best value is returned with
    the buildings' summed heat (quarters,) kW of the last step. `days_lp`: each building's DayLp of the
    day (`condense`); `end`: per building (stored-heat weights, minimum J) or None; the band held hard
    (a building-day that cannot hold it is solved at the strict comfort price)."""
    n = days_lp[0].n
    loss = np.asarray(loss_kw[:n], float)
    pi = np.full(n, 1.0 / n)
    best, best_heat = -math.inf, np.zeros(n)
    for k in range(max(iterations, 1)):
        lam = pi * 1000.0 / QUARTER_H                  # the EUR/MWh at which solve_day prices a kW at pi
        heat = np.zeros(n)
        for j, d in enumerate(days_lp):
            w, e_min = (None, None) if end is None or end[j] is None else end[j]
            out = solve_day(d, band_c, lam, None, w, e_min)
            if out is None:
                out = (solve_day(d, band_c, lam, STRICT_EUR_PER_KH, w, e_min)
                       or solve_day(d, band_c, lam, STRICT_EUR_PER_KH))
            if out is not None:
                heat += out[0]
        value = float(pi @ (heat + loss))
        if value > best:
            best, best_heat = value, heat
        s = heat + loss
        spread = float(s.max() - s.min())
        if spread <= 1e-9:
            break
        pi = _project_simplex(pi + (s - s.mean()) / (spread * n * (k + 1)))
    return best, best_heat


class MidnightStates(DefaultController):
    """The default controller, recording the plant's true building states at every midnight
    (the bound starts each building-day there). `states[d]`: (3, buildings) air, envelope, heating C."""

    def __init__(self, plant):
        self.plant = plant
        self.states = [self._now()]

    def _now(self) -> np.ndarray:
        p = self.plant
        return np.stack([p.air_c, p.envelope_c, p.heating_c]).astype(float)

    def end_day(self, peak_kw: float, x_next_day: np.ndarray) -> None:
        self.states.append(self._now())


def share_window(days: int) -> slice:
    """Days 40-80 of the run, or the whole run when it is shorter than 80 days."""
    lo, hi = SHARE_WINDOW_DAYS
    return slice(lo, hi) if days >= hi else slice(0, days)


def least_loss_kw(*arms) -> np.ndarray:
    """The bound's pipe loss per quarter, kW: the least any of these arms lost in that quarter (a network that
    carries heat in bursts loses less than one that always flows; the least measured loss keeps the bound on
    the low side)."""
    return np.min(np.stack([np.asarray(a.pipe_loss_kwh, float) for a in arms]), axis=0) / QUARTER_H


def arbitrage_bound(plant, inputs, start_row: int, days: int, band_c, lam: np.ndarray, loss_arms,
                    matched: bool = True, progress: bool = False, kh_needed: float | None = None) -> BoundResult:
    """Solve the run's bound from the plant's initial state: strict on every day; the comfort-price grid
    over the share window only, chained from the strict bound's state at the window's first midnight
    (outside the window every price keeps the strict solution). `progress`: a bar per building on stderr.

    The grid is solved from its dearest comfort price down and stops at the first price whose K h over the
    window reach `kh_needed` (the most any arm spent; None: the whole grid). The frontier is convex, so a
    price whose point lies beyond every arm's comfort gives no arm a higher matched bound than the price
    before it: the cheap-comfort tail (the buildings far outside the band, the cap binding most, the most
    column-generation rounds) would cost most of the solve time and change no share."""
    loss_kw = least_loss_kw(*loss_arms)
    sc = plant.scenario
    x0 = np.stack([plant.air_c, plant.envelope_c, plant.heating_c]).astype(float)
    common = dict(p_max_kw=sc.chp.max_thermal_kw, dt_s=plant.dt_s, supply_c=sc.chp.supply_temp_c, gains=plant.gains)
    n_b = plant.b.n
    w = share_window(days)
    grid = sorted(MU_GRID_EUR_PER_KH, reverse=True)
    frac = len(grid) * (w.stop - w.start) / days if matched else 0.0   # per building, in strict ones
    bar = Progress(round(n_b * (1 + frac)), f"bound {n_b} buildings x {days} days", enabled=progress)
    res = solve_bound(plant.b, inputs, start_row, days, x0, band_c, lam, loss_kw, mu_grid=(),
                      progress=bar.update, **common)
    if not matched:
        bar.close()
        return res
    sl = slice(w.start * QUARTERS_PER_DAY, w.stop * QUARTERS_PER_DAY)
    for k, mu in enumerate(grid):
        done = n_b * (1 + k * (w.stop - w.start) / days)
        win = solve_bound(plant.b, inputs, start_row + sl.start, w.stop - w.start, res.midnight_states[w.start],
                          band_c, lam[sl], loss_kw[sl], mu_grid=(mu,), with_strict=False,
                          progress=lambda i, done=done: bar.update(done + frac / len(grid) * i), **common)
        _merge_window(res, win, mu, w, sl)
        if kh_needed is not None and float(win.day_kh(mu).sum()) >= kh_needed:     # summed as frontier() sums
            break
    bar.close()
    res.mu_eur_per_kh = sorted(res.heat_kw)
    return res


def _merge_window(res: BoundResult, win: BoundResult, mu: float, w: slice, sl: slice) -> None:
    """Put the window's solve at comfort price mu into the run's bound: the strict solution outside the window
    (days w, quarters sl), the window's inside, its solve statistics added."""
    res.heat_kw[mu] = res.heat_kw[res.strict].copy()
    res.kh[mu] = res.kh[res.strict].copy()
    res.heat_kw[mu][sl] = win.heat_kw[mu]
    res.kh[mu][sl] = win.kh[mu]
    res.day_gap_eur[mu] = res.day_gap_eur[res.strict].copy()
    res.day_gap_eur[mu][w] = win.day_gap_eur[mu]
    res.solve_s += win.solve_s
    res.solves += win.solves
    res.infeasible += win.infeasible
    res.capped_days += win.capped_days
    res.cap_iterations += win.cap_iterations
    res.cap_gap_eur += win.cap_gap_eur
    res.cap_violations.update(win.cap_violations)


def peak_bound_days(plant, inputs, start_row: int, days: int, midnight: np.ndarray, band_c, default_arm,
                    tol_kw: float = PEAK_TOL_KW, max_iter: int = PEAK_MAX_ITER, progress: bool = False) -> PeakBound:
    """The peak bound of every day (`peak.peak_day`, to a gap of `tol_kw` kW or after `max_iter` rounds) from the
    default's midnight states (days + 1, 3, buildings), each day ending with at least the default's stored heat,
    over the default arm's pipe losses. Per day: the value, the least peak found (the peak of the master's plan
    mixture, a plan on the model; the yardstick reports it because arms are measured against peaks plans reach,
    and it is within the gap of the optimum), the Lagrangian lower bound, the gap, the rounds and the solve time."""
    t0 = time.perf_counter()
    loss_kw = np.asarray(default_arm.pipe_loss_kwh, float) / QUARTER_H
    sc = plant.scenario
    nq = days * QUARTERS_PER_DAY
    qms = [quarter_models(plant.b, i, inputs, start_row, nq, plant.dt_s, sc.chp.supply_temp_c, gains=plant.gains)
           for i in range(plant.b.n)]
    wts = [stored_heat_weights(plant.b, i) for i in range(plant.b.n)]
    solvers = [_DaySolver() for _ in range(plant.b.n)]      # each building's bases carry to its next day
    out = []
    bar = Progress(days, f"peak bound {plant.b.n} buildings x {days} days", enabled=progress)
    for d in range(days):
        t = d * QUARTERS_PER_DAY
        lps = [condense(qm, t, QUARTERS_PER_DAY, midnight[d, :, i]) for i, qm in enumerate(qms)]
        end = [(wts[i], float(wts[i] @ midnight[d + 1, :, i])) for i in range(plant.b.n)]
        out.append(peak_day(lps, band_c, loss_kw[t:t + QUARTERS_PER_DAY], end, tol_kw, max_iter, solvers))
        bar.update(d + 1)
    bar.close()
    return PeakBound(out, time.perf_counter() - t0)
