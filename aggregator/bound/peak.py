"""The peak-shaving bound of one day, solved to a proven gap by column generation over the buildings' own LPs.

The day's least largest 15-min CHP power: min z s.t. sum_b Q_b,t + L_t <= z in every quarter t, each building's
heat Q_b a plan of its own day LP (model.day_lp: the band held hard; a building-day that cannot hold it at all is
solved at the strict comfort price, its K h priced in the objective as `drivers.peak_bound_exact_kw` prices them),
each day ending with at least the given stored heat.

Dantzig-Wolfe (`solver.solve_coupled`): the master mixes each building's plans found so far, min z + sum_bk
lambda_bk f_bk with sum_k lambda_bk = 1 per building and sum_bk lambda_bk Q_bk,t - z <= -L_t (f_bk: the plan's
priced K h, 0 for a building held in the band). The free peak z enters as one more block whose plans are
(z, -z per quarter) for z in [0, z_hi], z_hi the peak of the start plans (so the first master is feasible and the
block's mixtures are every z up to it). The master's quarter duals pi >= 0 sum to 1 at its optimum (z's reduced
cost); each building then prices them into its LP (its heat at pi, solve_day at lam = pi 1000 / QUARTER_H EUR/MWh)
and the Lagrangian value sum_b min (pi.Q_b + f_b) + pi.L + min_z z (1 - sum pi) is below the coupled optimum
(weak duality), while the master's value is above it (a building-wise mixture of plans is a plan: each building's
LP is convex). The search stops when the two are within `PEAK_TOL_KW`.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dhn.aggregator.bound.model import STRICT_EUR_PER_KH, DayLp
from dhn.aggregator.bound.solver import Plan, _DaySolver, _map, solve_coupled, solve_day
from dhn.clock import QUARTER_H

log = logging.getLogger(__name__)

PEAK_TOL_KW = 0.5
"""A day's column generation stops when its master is within this of its Lagrangian bound, kW."""
PEAK_MAX_ITER = 300
"""Rounds of column generation per day at most; a day that reaches them reports the gap it reached."""


@dataclass
class PeakDay:
    """One day's peak bound: the least peak found (the master's plan) and the Lagrangian lower bound, kW."""

    value_kw: float             # the largest quarter of the master's plan mixture: a plan on the model
    lower_kw: float             # no plan with at most the master's priced K h has a lower peak
    iterations: int             # column-generation rounds
    solve_s: float
    heat_kw: np.ndarray         # (quarters,) the buildings' summed heat of the master's plan
    strict_buildings: int = 0   # buildings that could not hold the band (solved at the strict comfort price)
    unsolved_buildings: int = 0  # buildings without any solution (their heat left at 0)

    @property
    def gap_kw(self) -> float:
        return self.value_kw - self.lower_kw


class _PeakBuilding:
    """One building-day's pricing LP, loaded in its own HiGHS instance: the band held hard with the end
    condition, else at the strict comfort price with it, else at the strict price without it (`peak_bound_kw`'s
    fallbacks); later prices only change the heat's costs and start from the last basis."""

    def __init__(self, d: DayLp, band_c: tuple[float, float], end: tuple[np.ndarray, float] | None,
                 solver: _DaySolver):
        self.d, self.band_c, self.solver = d, band_c, solver
        self.w, self.e_min = (None, None) if end is None else end
        self.strict = False
        self.solved = True

    def first(self, pi: np.ndarray) -> Plan:
        """The building's best plan at quarter weights pi, choosing its LP (class doc); the zero plan when none
        of them has a solution (the building then stays at it)."""
        lam = pi * 1000.0 / QUARTER_H                 # the EUR/MWh at which solve_day prices a kW at pi
        s, d, band = self.solver, self.d, self.band_c
        out = solve_day(d, band, lam, None, self.w, self.e_min, solver=s)
        if out is None:
            self.strict = True
            out = (solve_day(d, band, lam, STRICT_EUR_PER_KH, self.w, self.e_min, solver=s)
                   or solve_day(d, band, lam, STRICT_EUR_PER_KH, solver=s))
        if out is None:
            self.solved = False
            return 0.0, np.zeros(d.n)
        return s.objective() - float(pi @ out[0]), out[0]

    def price(self, pi: np.ndarray) -> Plan | None:
        """(priced K h, heat (quarters,) kW) of the building's best plan at quarter weights pi, its K h the LP's
        own minimum less pi.Q (the K h recounted from the air would price HiGHS's feasibility tolerance at the
        strict price); None when HiGHS finds no proven optimum."""
        if not self.solved:
            return 0.0, np.zeros(self.d.n)
        x = self.solver.resolve(pi)
        if x is None:
            return None
        q = x[:self.d.n]
        return self.solver.objective() - float(pi @ q), q


def _peak_plan(z: float, n: int) -> Plan:
    """The peak block's plan at z: cost z, -z in every quarter's row."""
    return z, np.full(n, -z)


def peak_day(days_lp: Sequence[DayLp], band_c: tuple[float, float], loss_kw: np.ndarray,
             end: Sequence[tuple[np.ndarray, float] | None] | None = None, tol_kw: float = PEAK_TOL_KW,
             max_iter: int = PEAK_MAX_ITER, solvers: Sequence[_DaySolver] | None = None) -> PeakDay:
    """The day's least largest 15-min CHP power sum_b Q_b,t + L_t (module doc), to a gap of `tol_kw` or after
    `max_iter` rounds. `days_lp`: each building's DayLp of the day (`condense`); `end`: per building (stored-heat
    weights, minimum J) or None; `solvers`: one HiGHS instance per building (default: new ones). The start plans
    are each building's best at uniform weights (the Lagrangian's first step)."""
    t0 = time.perf_counter()
    n = days_lp[0].n
    loss = np.asarray(loss_kw[:n], float)
    solvers = list(solvers) if solvers is not None else [_DaySolver() for _ in days_lp]
    blds = [_PeakBuilding(d, band_c, None if end is None else end[i], solvers[i]) for i, d in enumerate(days_lp)]
    uniform = np.full(n, 1.0 / n)
    start = _map(lambda b: b.first(uniform), blds)
    z_hi = float(np.max(np.sum([u for _, u in start], axis=0) + loss))

    def price(pi: np.ndarray) -> list[Plan | None]:
        z = z_hi if float(pi.sum()) > 1.0 else 0.0
        return _map(lambda b: b.price(pi), blds) + [_peak_plan(z, n)]

    initial = [[pl] for pl in start] + [[_peak_plan(0.0, n), _peak_plan(z_hi, n)]]
    res = solve_coupled(initial, price, -loss, tol_kw, max_iter)
    if res is None:
        raise ValueError("peak_day: the start plans admit no master solution (the peak block's z_hi should)")
    nb = len(blds)
    heat = sum(w @ np.stack([u for _, u in res.plans[b]]) for b, w in enumerate(res.weights[:nb]))
    priced_kh = sum(float(w @ np.array([f for f, _ in res.plans[b]])) for b, w in enumerate(res.weights[:nb]))
    lower = res.lower - priced_kh if math.isfinite(res.lower) else -math.inf
    day = PeakDay(float(np.max(heat + loss)), float(lower), res.iterations, time.perf_counter() - t0,
                  np.asarray(heat, float), sum(b.strict for b in blds), sum(not b.solved for b in blds))
    if not day.gap_kw <= tol_kw:
        log.warning("peak bound: %d rounds left a gap of %.3g kW (tolerance %.3g)", day.iterations, day.gap_kw, tol_kw)
    return day


@dataclass
class PeakBound:
    """The peak bound of every day of a run (`drivers.peak_bound_days`), and the whole solve's time."""

    days: list[PeakDay]
    solve_s: float

    def _of(self, key: str) -> np.ndarray:
        return np.array([getattr(p, key) for p in self.days], float)

    @property
    def value_kw(self) -> np.ndarray:
        return self._of("value_kw")

    @property
    def lower_kw(self) -> np.ndarray:
        return self._of("lower_kw")

    @property
    def gap_kw(self) -> np.ndarray:
        return self._of("gap_kw")

    @property
    def iterations(self) -> np.ndarray:
        return self._of("iterations").astype(int)

    @property
    def day_solve_s(self) -> np.ndarray:
        return self._of("solve_s")
