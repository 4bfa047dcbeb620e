"""Cost functions and yardsticks (pure).

CHP: P_T + phi P_e = eta P_I with phi = P_T / P_e, hence P_e = P_T / phi and P_I = 2 P_T / eta.
Effective thermal price lambda_t = (gas P_I - price_t P_e) / P_T = 2 gas / eta - price_t / phi (EUR/MWh_th).
Arbitrage cost of a quarter: P_T lambda_t dt. Peak-shaving cost of a day: max 15-min mean P_T.
"""
from __future__ import annotations

import numpy as np

from dhn.clock import QUARTER_H


def thermal_price_eur_mwh(price_eur_mwh, gas_eur_mwh: float = 38.6, eta: float = 0.97, phi: float = 0.93):
    """lambda_t: the net cost of one MWh of CHP heat when its electricity sells at the day-ahead price."""
    return 2.0 * gas_eur_mwh / eta - np.asarray(price_eur_mwh, dtype=float) / phi


def quarter_cost_eur(power_kw, lam_eur_mwh):
    """P_T lambda_t dt for quarter-hours (arrays broadcast), EUR."""
    return np.asarray(power_kw, dtype=float) / 1000.0 * np.asarray(lam_eur_mwh, dtype=float) * QUARTER_H


def arbitrage_lower_bound_eur(energy_mwh: float, lam_eur_mwh: np.ndarray, p_max_kw: float) -> float:
    """The paper's lower bound: the day's energy at full CHP power in the cheapest-heat quarters
    (highest electricity price), EUR."""
    order = np.argsort(np.asarray(lam_eur_mwh), kind="stable")
    left = energy_mwh
    cost = 0.0
    per_q = p_max_kw / 1000.0 * QUARTER_H
    for i in order:
        take = min(per_q, left)
        if take <= 0:
            break
        cost += take * lam_eur_mwh[i]
        left -= take
    return float(cost)


def metric_m(cost: float, baseline: float, lower_bound: float) -> float | None:
    """M = (cost - baseline) / (lower_bound - baseline): 0 = default controller, 1 = lower bound."""
    den = lower_bound - baseline
    if abs(den) < 1e-9:
        return None
    return float((cost - baseline) / den)
