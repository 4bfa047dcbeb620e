"""Blocks coupled by a shared capacity, solved by column generation (Dantzig-Wolfe; pure logic).

The problem: min sum_b f_b(x_b) over each block's convex feasible set, with sum_b u_b(x_b) <= cap in every
period, f_b and u_b linear (each block an LP). The restricted master mixes the plans found so far,
min sum_bk f_bk w_bk with sum_k w_bk = 1 per block and sum_bk u_bk w_bk <= cap; its duals price the
capacity (nu >= 0 per period); each block then answers with its best plan at prices f + nu . u. For every
nu >= 0, sum_b min_x (f_b + nu . u_b) - nu . cap is below the coupled optimum (weak duality), and the master's
value is above it (a mixture of plans is a plan: each block's set is convex), so the gap between the two
bounds the error; the search stops when it is below `tol`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import highspy
import numpy as np

SMOOTHING = 0.5
"""Wentges smoothing of the prices (0: plain column generation); on the shipped plant's capped days 0.5 took
a fifth fewer rounds than none, 0.8 none fewer."""

Plan = tuple[float, np.ndarray]
"""(f_b(x), u_b(x) per period) of one block's plan."""


@dataclass
class CoupledResult:
    weights: list[np.ndarray]      # per block, the weight of each of its plans (sum 1)
    plans: list[list[Plan]]        # per block, the plans found
    upper: float                   # the master's value: a plan of the coupled problem
    lower: float                   # the best Lagrangian value: no plan is cheaper
    iterations: int
    nu: np.ndarray                 # the capacity prices of the last round


class _Master:
    """The restricted master in one HiGHS instance: rows are the blocks' convexity (= 1), then the capacity
    (<= cap); each plan added is a column, and each solve starts from the last basis."""

    def __init__(self, n_blocks: int, cap: np.ndarray):
        self.nb, self.n = n_blocks, cap.size
        self.h = highspy.Highs()
        self.h.silent()
        self.h.setOptionValue("threads", 1)
        inf = highspy.kHighsInf
        lo = np.r_[np.ones(n_blocks), np.full(cap.size, -inf)]
        hi = np.r_[np.ones(n_blocks), cap]
        self.h.addRows(lo.size, lo, hi, 0, np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))
        self.owner: list[int] = []

    def add(self, block: int, plan: Plan) -> None:
        f, u = plan
        nz = np.nonzero(u)[0]
        idx = np.r_[block, self.nb + nz].astype(np.int32)
        val = np.r_[1.0, u[nz]]
        self.h.addCols(1, np.array([f]), np.zeros(1), np.full(1, highspy.kHighsInf), idx.size,
                       np.zeros(1, np.int32), idx, val)
        self.owner.append(block)

    def solve(self):
        """(weights per block, value, capacity prices nu >= 0, block prices sigma) or None when infeasible."""
        self.h.run()
        if self.h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        sol = self.h.getSolution()
        x = np.maximum(np.asarray(sol.col_value, float), 0.0)
        y = np.asarray(sol.row_dual, float)
        owner = np.asarray(self.owner)
        w = [x[owner == b] for b in range(self.nb)]
        return w, float(self.h.getInfo().objective_function_value), np.maximum(-y[self.nb:], 0.0), y[:self.nb]


def solve_coupled(initial: Sequence[Sequence[Plan]], price: Callable[[np.ndarray], list[Plan | None]], cap: np.ndarray,
                  tol: float, max_iter: int = 60, smoothing: float = SMOOTHING) -> CoupledResult | None:
    """Column generation (module doc) from `initial` plans per block, which must hold a mixture within `cap`
    (e.g. each block's least-use plan). price(nu) -> each block's best plan at costs f + nu . u, or None for a
    block whose LP found no proven optimum: that round then adds no plan for it and does not count towards the
    Lagrangian bound (any plan in its place would not be the minimum the bound needs). None when the initial
    plans admit no mixture within the capacity.

    `smoothing` (Wentges): the blocks are priced at a mix of the best Lagrangian prices so far and the
    master's, smoothing * best + (1 - smoothing) * master, which damps the master's jumping duals; a round
    whose plans do not improve the master (mis-pricing) or whose prices do not raise the Lagrangian bound is
    followed by one at the master's own prices."""
    cap = np.asarray(cap, float)
    plans = [list(bp) for bp in initial]
    master = _Master(len(plans), cap)
    for b, bp in enumerate(plans):
        for pl in bp:
            master.add(b, pl)
    lower = -np.inf
    nu_best = None
    alpha = smoothing
    for it in range(1, max_iter + 1):
        out = master.solve()
        if out is None:
            return None
        w, upper, nu, sigma = out
        nu_price = nu if nu_best is None or alpha <= 0.0 else alpha * nu_best + (1.0 - alpha) * nu
        best = price(nu_price)
        priced = all(pl is not None for pl in best)
        value = (sum(f + float(nu_price @ u) for f, u in best) - float(nu_price @ cap)) if priced else -np.inf
        raised = value > lower
        if raised:
            lower, nu_best = value, nu_price
        if upper - lower <= tol:
            return CoupledResult(w, plans, upper, lower, it, nu)
        improving = 0
        for b, pl in enumerate(best):
            if pl is None:
                continue
            f, u = pl
            better = f + float(nu @ u) < sigma[b] - 1e-12
            improving += better
            if better or nu_price is not nu:
                plans[b].append((f, u))
                master.add(b, (f, u))
        alpha = smoothing if improving and raised else 0.0
    w, upper, nu, _ = master.solve()
    return CoupledResult(w, plans, upper, lower, max_iter, nu)
