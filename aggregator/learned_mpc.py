"""A model-based learner: receding-horizon MPC on a model of the cluster learned from its own measurements.

Unlike aggregator.mpc (a yardstick that knows the buildings' true parameters and states), this controller
knows nothing of the buildings. It records the measured mean air temperature, CHP power and weather every
quarter-hour and refits a model of their relation at every midnight on all the quarters recorded so far
(aggregator.response_model: the mean air temperature as filtered power, weather and time of day). Every
quarter-hour it plans the cheapest CHP powers that keep the predicted mean air temperature in the band
(aggregator.mpc.solve_lp; the prediction shifted by the measured minus the modelled temperature now, as
the yardstick MPC does), to the end of the next day: on the next day's prices from 13:00, when they are
published, and before on today's prices again (a persistence forecast).

It sees only what the aggregator hands it (aggregator.logic.AggregatorLogic): the published prices and
the latest weather forecast each quarter-hour (`observe`, aggregator.controllers.QuarterInfo), which give
the future rows of the plan; its past (the model's fit and its advance from quarter to quarter) is the
weather of the quarters gone by as measured: the outdoor temperature of the readings, and the irradiance
and wind of the run's data at those quarters, which count as measured. The first `warmup_days` it runs the
rule (aggregator.rule), whose all-or-nothing schedule excites the model well.

`to_state`/`load_state` record and put back everything its decisions depend on (aggregator.learned_mpc_state),
so `dhn swarm --resume` continues it. Its model is `response_model`, not `model`: the swarm's journal puts a
controller's `model` back from its policy table, which holds fitted Q-iterations only.
"""
from __future__ import annotations

import numpy as np

from dhn.aggregator.controllers import QUARTERS_PER_DAY, DayContext, DefaultController, QuarterInfo
from dhn.aggregator.learned_mpc_state import controller_state, load_controller_state
from dhn.aggregator.mpc import DEFAULT_BAND_C, SLACK_EUR_PER_K_QUARTER, solve_lp
from dhn.aggregator.response_model import FilterBankModel, Weather
from dhn.aggregator.rule import RuleController
from dhn.aggregator.state import MEASURED_FEATURES

WARMUP_DAYS = 7
DROPPABLE_INPUTS = ("sun", "wind")
"""Inputs the model and the plan can do without (`drop`: held at zero)."""


class LearnedMpcController(DefaultController):
    """MPC on a learned model of the mean air temperature (see the module doc)."""

    name = "lmpc"
    uses_market = True
    features = MEASURED_FEATURES

    def __init__(self, p_max_kw: float, band_c: tuple[float, float] = DEFAULT_BAND_C, warmup_days: int = WARMUP_DAYS,
                 u_max_frac: float = 0.95, slack_eur_per_kq: float = SLACK_EUR_PER_K_QUARTER,
                 prices_known_from_quarter: int | None = None, forecast_prices: bool = True,
                 days_ahead: int = 1, drop: tuple[str, ...] = (), **model_kw):
        """`prices_known_from_quarter`: plan on the next day's prices only from this quarter-hour (a diagnostic;
        it can only delay the publication, None: as published); `forecast_prices`: before the next day's
        prices are published, price it like the last published day (False: end the plan there); `days_ahead`:
        days planned after today, within the forecasts' 48 h; `drop`: inputs out of DROPPABLE_INPUTS held
        at zero in the model and the plan."""
        self.p_max_kw = float(p_max_kw)
        self.band_c = (float(band_c[0]), float(band_c[1]))
        self.warmup_days = int(warmup_days)
        self.prices_known_from = None if prices_known_from_quarter is None else int(prices_known_from_quarter)
        self.forecast_prices = bool(forecast_prices)
        if days_ahead < 1:
            raise ValueError("LearnedMpcController: days_ahead must be >= 1")
        self.days_ahead = int(days_ahead)
        if not set(drop) <= set(DROPPABLE_INPUTS):
            raise ValueError(f"LearnedMpcController: drop takes {', '.join(DROPPABLE_INPUTS)}, got {tuple(drop)}")
        self.drop = tuple(drop)
        self.model_kw = dict(model_kw)
        self.u_max_kw = float(u_max_frac) * self.p_max_kw
        self.slack = float(slack_eur_per_kq)
        self.warmup = RuleController(p_max_kw, "arbitrage")
        self.response_model: FilterBankModel | None = None
        self.info: QuarterInfo | None = None
        self.day = 0
        self.rows: list[int] = []
        self.air_c: list[float] = []
        self.power_kw: list[float] = []
        self.measured: tuple[int, float, list[float], float] | None = None   # this quarter's row and weather
        self.past_outdoor_c: list[float] = []
        self.past_solar_w_m2: list[list[float]] = []
        self.past_wind_m_s: list[float] = []
        self.last_air_c = float("nan")
        self.fit_log: list[dict] = []
        self.log: list[dict] = []

    @classmethod
    def for_plant(cls, plant, inputs=None, **kw) -> LearnedMpcController:
        """The learner for this freshly built plant: its CHP's limit (no building parameter is read; `inputs`
        is not read either: the weather and the prices come from the aggregator's logic)."""
        return cls(plant.scenario.chp.max_thermal_kw, **kw)

    def to_state(self) -> dict:
        """Everything its future decisions depend on, as plain values and arrays (aggregator.learned_mpc_state)."""
        return controller_state(self)

    def load_state(self, state: dict) -> None:
        """Put `to_state` output back into a controller built with the same arguments (LearnedMpcStateError,
        naming the key, for a state that is incomplete, damaged or of another configuration)."""
        load_controller_state(self, state)

    def _held(self, outdoor_c, solar_w_m2, wind_m_s) -> Weather:
        """Weather rows with the dropped inputs held at zero."""
        solar = np.zeros_like(solar_w_m2) if "sun" in self.drop else solar_w_m2
        wind = np.zeros_like(wind_m_s) if "wind" in self.drop else wind_m_s
        return Weather(outdoor_c, solar, wind)

    def begin_day(self, ctx: DayContext, x_day: np.ndarray) -> None:
        self.day = ctx.day
        self.warmup.begin_day(ctx, x_day)

    def observe(self, info: QuarterInfo) -> None:
        """This quarter-hour's measured weather, latest forecast and published prices (before setpoint_kw)."""
        self.info = info
        self.measured = (int(info.step), float(info.outdoor_c), [float(v) for v in info.solar_w_m2],
                         float(info.wind_m_s))

    def _plan_prices(self, info: QuarterInfo, quarter: int) -> tuple[np.ndarray, int, int]:
        """(heat price of each planned quarter, planned quarters n, quarters of them priced as published)."""
        published = info.lam_eur_mwh                    # whole published days from today's midnight
        known_days = len(published) // QUARTERS_PER_DAY
        if self.prices_known_from is not None and quarter < self.prices_known_from:
            known_days = 1
        known = QUARTERS_PER_DAY * known_days - quarter
        n = (1 + self.days_ahead) * QUARTERS_PER_DAY - quarter if self.forecast_prices else known
        n = min(n, info.steps_left, info.forecast_rows_left)
        j = np.arange(n)
        # the days not yet published priced like the last published one, by time of day
        last_day = (known_days - 1) * QUARTERS_PER_DAY
        idx = np.where(j < known, quarter + j, last_day + (quarter + j) % QUARTERS_PER_DAY)
        return published[idx], n, known

    def setpoint_kw(self, quarter: int, x: np.ndarray) -> float:
        """Plan the horizon on the model refitted last midnight; the first quarter's power is the setpoint."""
        m = self.response_model
        if m is None:
            return self.warmup.setpoint_kw(quarter, x)
        info = self.info
        row = info.step
        lam, n, known = self._plan_prices(info, quarter)
        rows = np.arange(row, row + n)
        free, gain = m.predict_affine(self._held(*info.weather_ahead(n)), rows % QUARTERS_PER_DAY)
        free = free + (float(x[1]) - m.output_c())
        plan, res = solve_lp(lam, free, gain, self.band_c[0], self.band_c[1], self.u_max_kw, self.slack)
        u = float(min(max(plan[0], 0.0), self.u_max_kw))
        self.log.append({"row": row, "horizon": n, "known": min(known, n), "setpoint_kw": u,
                         "pred_air_c": float(free[0] + gain[0] @ plan)})
        return u

    def end_quarter(self, quarter: int, x, u, power_kw: float, x_next) -> None:
        self.warmup.end_quarter(quarter, x, u, power_kw, x_next)
        step, outdoor_c, solar_w_m2, wind_m_s = self.measured
        self.rows.append(step)
        self.past_outdoor_c.append(outdoor_c)
        self.past_solar_w_m2.append(solar_w_m2)
        self.past_wind_m_s.append(wind_m_s)
        self.air_c.append(float(x[1]))
        self.power_kw.append(float(power_kw))
        self.last_air_c = float(x_next[1])
        if self.response_model is not None:
            row = np.array([self.rows[-1]])
            weather = self._held(np.array([outdoor_c]), np.array([solar_w_m2]), np.array([wind_m_s]))
            self.response_model.advance(power_kw, weather, row % QUARTERS_PER_DAY)
        if self.log and self.log[-1]["row"] == self.rows[-1]:
            self.log[-1]["air_c"] = self.last_air_c

    def end_day(self, peak_kw: float, x_next_day: np.ndarray) -> None:
        if self.day + 1 < self.warmup_days:
            return
        rows = np.asarray(self.rows)
        past = self._held(np.asarray(self.past_outdoor_c), np.asarray(self.past_solar_w_m2).reshape(-1, 4),
                          np.asarray(self.past_wind_m_s))
        self.response_model = FilterBankModel(**self.model_kw).fit(
            np.r_[self.air_c, self.last_air_c], np.asarray(self.power_kw), past, rows % QUARTERS_PER_DAY)
        self.fit_log.append({"day": self.day, "one_step_rmse_c": self.response_model.rmse_c_, "fit_s": 0.0})

    def stats(self) -> dict:
        err = [r["air_c"] - r["pred_air_c"] for r in self.log if "air_c" in r]
        return {"fits": len(self.fit_log),
                "one_step_air_error_rmse_c": float(np.sqrt(np.mean(np.square(err)))) if err else None}
