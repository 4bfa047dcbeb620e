"""The physical yardstick: a perfect-foresight LP over every building's own linear model (pure logic).

What the buildings can give at best, with perfect knowledge of every parameter, the weather, the sun, the gains
and the prices, and a free hand on every building's heat (no market, no PI, no network dynamics): no controller
that sends heat through the real network can do better at the same comfort, up to the approximations listed in
the modules.

- `model`: each building's exact quarter-hour maps of the plant's RC model, condensed on a day's 96 heat values,
  and the building-day LP (band, substation heat limit, end-of-day storage credit, comfort slacks);
- `solver`: the building-day LP on reused, warm-started HiGHS instances (heat-limit rows kept lazy), and a day
  whose buildings share the CHP cap solved by column generation over their own LPs;
- `peak`: a day's least largest CHP power, solved by column generation over the buildings' own LPs to a gap;
- `drivers`: the bound over a run: every day chained from the plant's initial state, strict and at each comfort
  price (the frontier and the comfort-matched bound), and the peak-shaving bound per day.
"""
from dhn.aggregator.bound.drivers import (
    SHARE_WINDOW_DAYS,
    BoundResult,
    MidnightStates,
    arbitrage_bound,
    frontier_plan_cost_eur,
    least_loss_kw,
    matched_cost_eur,
    peak_bound_days,
    peak_bound_exact_kw,
    peak_bound_kw,
    share_window,
    solve_bound,
)
from dhn.aggregator.bound.model import (
    AIR,
    ENV,
    HEAT,
    MU_GRID_EUR_PER_KH,
    POINTS,
    STRICT_EUR_PER_KH,
    DayLp,
    DayLpRows,
    QuarterModels,
    condense,
    day_lp,
    day_outcome,
    heat_limit_rows,
    limit_rows_of,
    quarter_models,
    stored_heat_weights,
)
from dhn.aggregator.bound.peak import PEAK_MAX_ITER, PEAK_TOL_KW, PeakBound, PeakDay, peak_day
from dhn.aggregator.bound.solver import (
    CAP_TOL_EUR,
    DUAL_TOL,
    LAZY_TOL,
    SMOOTHING,
    CoupledResult,
    Plan,
    _DaySolver,
    capped_day,
    solve_coupled,
    solve_day,
)

__all__ = [
    "AIR", "CAP_TOL_EUR", "DUAL_TOL", "ENV", "HEAT", "LAZY_TOL", "MU_GRID_EUR_PER_KH", "POINTS", "SHARE_WINDOW_DAYS",
    "SMOOTHING", "STRICT_EUR_PER_KH", "BoundResult", "CoupledResult", "DayLp", "DayLpRows", "MidnightStates",
    "PEAK_MAX_ITER", "PEAK_TOL_KW", "PeakBound", "PeakDay", "Plan", "QuarterModels", "_DaySolver", "arbitrage_bound",
    "capped_day", "condense", "day_lp", "day_outcome", "frontier_plan_cost_eur", "heat_limit_rows", "least_loss_kw",
    "limit_rows_of", "matched_cost_eur", "peak_bound_days", "peak_bound_exact_kw", "peak_bound_kw", "peak_day",
    "quarter_models", "share_window", "solve_bound", "solve_coupled", "solve_day", "stored_heat_weights",
]
