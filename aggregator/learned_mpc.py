"""A model-based learner: receding-horizon MPC on a model of the cluster learned from its own measurements.

Unlike aggregator.mpc (a yardstick that knows the buildings' true parameters and states), this controller
knows nothing of the buildings. It records the measured mean air temperature and CHP power every
quarter-hour and refits a model of their relation at every midnight on all the quarters recorded so far
(aggregator.response_model: the mean air temperature as filtered power, weather and time of day). Every
quarter-hour it plans the cheapest CHP powers that keep the predicted mean air temperature in the band
(aggregator.mpc.solve_lp; the prediction shifted by the measured minus the modelled temperature now, as
the yardstick MPC does), to the end of the next day: on the next day's prices from 13:00, when they are
published, and before on today's prices again (a persistence forecast); the weather is perfectly
forecast, as for every arm. The first `warmup_days` it runs the rule
(aggregator.rule), whose all-or-nothing schedule excites the model well.
"""
from __future__ import annotations

import numpy as np

from dhn.aggregator.controllers import QUARTERS_PER_DAY, DayContext, DefaultController
from dhn.aggregator.costs import thermal_price_eur_mwh
from dhn.aggregator.mpc import DEFAULT_BAND_C, SLACK_EUR_PER_K_QUARTER, solve_lp
from dhn.aggregator.response_model import FilterBankModel, Weather
from dhn.aggregator.rule import RuleController
from dhn.aggregator.state import MEASURED_FEATURES

WARMUP_DAYS = 7
PRICES_KNOWN_FROM_QUARTER = 52
"""The next day's prices are known from 13:00 (the day-ahead auction clears at noon). The plan always runs
to the end of the next day; before 13:00 it prices the next day like today (a persistence forecast, if
`forecast_prices`; otherwise the plan ends at midnight)."""


class LearnedMpcController(DefaultController):
    """MPC on a learned model of the mean air temperature (see the module doc)."""

    name = "lmpc"
    uses_market = True
    features = MEASURED_FEATURES
    HEAVY_STATE = ("model", "weather", "lam_all", "warmup")

    def __init__(self, weather: Weather, lam_all_eur_mwh: np.ndarray, start_row: int, p_max_kw: float,
                 band_c: tuple[float, float] = DEFAULT_BAND_C, warmup_days: int = WARMUP_DAYS,
                 u_max_frac: float = 0.95, slack_eur_per_kq: float = SLACK_EUR_PER_K_QUARTER,
                 prices_known_from_quarter: int = PRICES_KNOWN_FROM_QUARTER, forecast_prices: bool = True,
                 days_ahead: int = 1, **model_kw):
        self.weather = weather
        self.lam_all = np.asarray(lam_all_eur_mwh, dtype=float)
        self.start_row = int(start_row)
        self.p_max_kw = float(p_max_kw)
        self.band_c = (float(band_c[0]), float(band_c[1]))
        self.warmup_days = int(warmup_days)
        self.prices_known_from = int(prices_known_from_quarter)
        self.forecast_prices = bool(forecast_prices)
        if days_ahead < 1:
            raise ValueError("LearnedMpcController: days_ahead must be >= 1")
        self.days_ahead = int(days_ahead)
        self.model_kw = dict(model_kw)
        self.u_max_kw = float(u_max_frac) * self.p_max_kw
        self.slack = float(slack_eur_per_kq)
        self.warmup = RuleController(p_max_kw, "arbitrage")
        self.model: FilterBankModel | None = None
        self.day = 0
        self.rows: list[int] = []
        self.air_c: list[float] = []
        self.power_kw: list[float] = []
        self.last_air_c = float("nan")
        self.fit_log: list[dict] = []
        self.log: list[dict] = []

    @classmethod
    def for_plant(cls, plant, inputs, **kw) -> LearnedMpcController:
        """The learner for this freshly built plant: its CHP's heat price and limit, its start row, the
        weather of `inputs` (no building parameter is read)."""
        chp = plant.scenario.chp
        lam = thermal_price_eur_mwh(inputs.price_eur_mwh, chp.gas_eur_mwh, chp.eta, chp.phi)
        w = Weather(np.asarray(inputs.outdoor_c), np.asarray(inputs.solar_w_m2), np.asarray(inputs.wind_m_s))
        return cls(w, lam, plant.start_row, chp.max_thermal_kw, **kw)

    def _weather(self, rows: np.ndarray) -> Weather:
        w = self.weather
        return Weather(w.outdoor_c[rows], w.solar_w_m2[rows], w.wind_m_s[rows])

    def begin_day(self, ctx: DayContext, x_day: np.ndarray) -> None:
        self.day = ctx.day
        self.warmup.begin_day(ctx, x_day)

    def setpoint_kw(self, quarter: int, x: np.ndarray) -> float:
        """Plan the horizon on the model refitted last midnight; the first quarter's power is the setpoint."""
        row = self.start_row + self.day * QUARTERS_PER_DAY + quarter
        m = self.model
        if m is None:
            return self.warmup.setpoint_kw(quarter, x)
        # the horizon: to the end of the next day, on the prices known now (PRICES_KNOWN_FROM_QUARTER)
        known_days = 2 if quarter >= self.prices_known_from else 1
        known = QUARTERS_PER_DAY * known_days - quarter
        n = (1 + self.days_ahead) * QUARTERS_PER_DAY - quarter if self.forecast_prices else known
        n = min(n, len(self.lam_all) - row, len(self.weather.outdoor_c) - row)
        rows = np.arange(row, row + n)
        lam = self.lam_all[rows].copy()
        # the days not yet published priced like the last published one
        last_day = self.start_row + (self.day + known_days - 1) * QUARTERS_PER_DAY
        lam[known:] = self.lam_all[last_day + rows[known:] % QUARTERS_PER_DAY]
        free, gain = m.predict_affine(self._weather(rows), rows % QUARTERS_PER_DAY)
        free = free + (float(x[1]) - m.output_c())
        plan, res = solve_lp(lam, free, gain, self.band_c[0], self.band_c[1], self.u_max_kw, self.slack)
        u = float(min(max(plan[0], 0.0), self.u_max_kw))
        self.log.append({"row": row, "horizon": n, "known": min(known, n), "setpoint_kw": u,
                         "pred_air_c": float(free[0] + gain[0] @ plan)})
        return u

    def end_quarter(self, quarter: int, x, u, power_kw: float, x_next) -> None:
        self.warmup.end_quarter(quarter, x, u, power_kw, x_next)
        self.rows.append(self.start_row + self.day * QUARTERS_PER_DAY + quarter)
        self.air_c.append(float(x[1]))
        self.power_kw.append(float(power_kw))
        self.last_air_c = float(x_next[1])
        if self.model is not None:
            row = np.array([self.rows[-1]])
            self.model.advance(power_kw, self._weather(row), row % QUARTERS_PER_DAY)
        if self.log and self.log[-1]["row"] == self.rows[-1]:
            self.log[-1]["air_c"] = self.last_air_c

    def end_day(self, peak_kw: float, x_next_day: np.ndarray) -> None:
        if self.day + 1 < self.warmup_days:
            return
        rows = np.asarray(self.rows)
        self.model = FilterBankModel(**self.model_kw).fit(np.r_[self.air_c, self.last_air_c],
                                                          np.asarray(self.power_kw), self._weather(rows),
                                                          rows % QUARTERS_PER_DAY)
        self.fit_log.append({"day": self.day, "one_step_rmse_c": self.model.rmse_c_, "fit_s": 0.0})

    def stats(self) -> dict:
        err = [r["air_c"] - r["pred_air_c"] for r in self.log if "air_c" in r]
        return {"fits": len(self.fit_log),
                "one_step_air_error_rmse_c": float(np.sqrt(np.mean(np.square(err)))) if err else None}
