"""The rule-based baseline (`--controller rule`): what anyone could write without a model or learning.

Arbitrage: full CHP power in the cheapest-heat share of the day's quarter-hours, nothing in the
others (the agents below the band still draw, the market serves them first). The share is
yesterday's measured CHP energy over what full power delivers in 24 h: the rule looks at today's
prices (as the learner does) but at no demand beyond yesterday's.

Peak shaving: a flat request all day at yesterday's mean CHP power, corrected by the outdoor
forecast with the degree-day ratio (T_in - T_out,today) / (T_in - T_out,yesterday).

Day 0 has no yesterday: half of full power (arbitrage share 0.5; peak 0.5 P_max).
"""
from __future__ import annotations

import numpy as np

from dhn.aggregator.controllers import QUARTERS_PER_DAY, DayContext, DefaultController
from dhn.aggregator.state import ARBITRAGE_FEATURES
from dhn.physics import DESIGN_INDOOR_C

FIRST_DAY_SHARE = 0.5
DEGREE_DAY_MIN_K = 1.0
"""Floor of the degree-day difference, K, so a mild yesterday cannot blow the ratio up."""


def cheapest_quarters(lam_eur_mwh: np.ndarray, share: float) -> np.ndarray:
    """Boolean mask of the round(share x 96) quarters with the lowest heat price (ties: earliest first)."""
    lam = np.asarray(lam_eur_mwh, dtype=float)
    n = int(round(float(np.clip(share, 0.0, 1.0)) * lam.size))
    mask = np.zeros(lam.size, dtype=bool)
    mask[np.argsort(lam, kind="stable")[:n]] = True
    return mask


def energy_share(energy_kwh: float, p_max_kw: float) -> float:
    """Yesterday's energy over full power for 24 h, clipped to [0, 1]."""
    return float(np.clip(energy_kwh / (p_max_kw * 24.0), 0.0, 1.0))


def degree_day_power_kw(mean_power_kw: float, outdoor_yesterday_c: float, outdoor_today_c: float,
                        p_max_kw: float, indoor_c: float = DESIGN_INDOOR_C) -> float:
    """Yesterday's mean power scaled by the ratio of today's to yesterday's degree-days, in [0, P_max] kW."""
    ratio = max(indoor_c - outdoor_today_c, 0.0) / max(indoor_c - outdoor_yesterday_c, DEGREE_DAY_MIN_K)
    return float(np.clip(mean_power_kw * ratio, 0.0, p_max_kw))


def flat_request_kw(yesterday: tuple[float, float] | None, outdoor_today_c: float, p_max_kw: float) -> float:
    """The peak rule's flat request for today: yesterday's mean power (energy kWh / 24 h) scaled by the
    degree-day ratio of today's to yesterday's mean outdoor temperature; half of P_max without a yesterday.
    `yesterday`: (energy kWh over a whole day, mean outdoor C) or None."""
    if yesterday is None:
        return FIRST_DAY_SHARE * p_max_kw
    e, t_out = yesterday
    return degree_day_power_kw(e / 24.0, t_out, outdoor_today_c, p_max_kw)


class DailyEnergy:
    """Yesterday's whole-day CHP energy and today's mean outdoor forecast, kept as plain attributes (so a
    controller's to_state records them): `energy_kwh` and `quarters` measured so far today, `yesterday` =
    (energy kWh scaled to a whole day, mean outdoor C) or None, `outdoor_c` today's mean forecast."""

    def _reset_daily_energy(self) -> None:
        self.energy_kwh, self.quarters = 0.0, 0
        self.yesterday: tuple[float, float] | None = None
        self.outdoor_c = 0.0

    def _roll_daily_energy(self, ctx: DayContext) -> None:
        """At midnight: today's measurements become yesterday's; today's outdoor forecast is read."""
        if self.quarters:
            self.yesterday = (self.energy_kwh * QUARTERS_PER_DAY / self.quarters, self.outdoor_c)
        self.energy_kwh, self.quarters = 0.0, 0
        self.outdoor_c = float(np.mean(ctx.outdoor_c))

    def _count_energy(self, power_kw: float) -> None:
        """A quarter-hour of measured CHP power."""
        self.energy_kwh += float(power_kw) * 0.25
        self.quarters += 1


class RuleController(DailyEnergy, DefaultController):
    """The rule-based baseline for `objective` ("arbitrage" or "peak"); see the module doc."""

    name = "rule"
    uses_market = True
    features = ARBITRAGE_FEATURES

    def __init__(self, p_max_kw: float, objective: str = "arbitrage"):
        if objective not in ("arbitrage", "peak"):
            raise ValueError(f"rule: unknown objective {objective!r}")
        self.p_max_kw = float(p_max_kw)
        self.objective = objective
        self._reset_daily_energy()
        self.on = np.zeros(QUARTERS_PER_DAY, dtype=bool)
        self.flat_kw = 0.0
        self.log: list[dict] = []

    def begin_day(self, ctx: DayContext, x_day: np.ndarray) -> None:
        self._roll_daily_energy(ctx)
        self.p_max_kw = float(ctx.p_max_kw)
        if self.objective == "arbitrage":
            share = FIRST_DAY_SHARE if self.yesterday is None else energy_share(self.yesterday[0], self.p_max_kw)
            self.on = cheapest_quarters(ctx.lam_eur_mwh, share)
            self.log.append({"day": ctx.day, "share": share})
        else:
            self.flat_kw = flat_request_kw(self.yesterday, self.outdoor_c, self.p_max_kw)
            self.log.append({"day": ctx.day, "flat_kw": self.flat_kw})

    def setpoint_kw(self, quarter: int, x: np.ndarray) -> float:
        if self.objective == "peak":
            return self.flat_kw
        return self.p_max_kw if self.on[quarter] else 0.0

    def end_quarter(self, quarter: int, x, u, power_kw: float, x_next) -> None:
        self._count_energy(power_kw)
