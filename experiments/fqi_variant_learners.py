"""The learners `fqi_variants.py` screens: the arbitrage learner with the variants of that script's doc
(`VariantFqi`), its per-action regression (`PerActionFqi`) and the price-rank rule (`PriceRankRule`).

Built on the public learner (aggregator.controllers.FqiArbitrage, fit_arbitrage_q, fqi_estimator,
aggregator.fqi.FittedQIteration); `PerActionFqi` overrides FittedQIteration's per-ensemble fit hook
(`fit_forest`, calling the shipped `extra_trees`), the estimator's public extension points.
"""
from __future__ import annotations

import numpy as np
from sklearn import config_context

from dhn.aggregator.controllers import DefaultController, FqiArbitrage, Transitions, fit_arbitrage_q
from dhn.aggregator.costs import quarter_cost_eur
from dhn.aggregator.exploration import harmonic_temperature
from dhn.aggregator.fqi import FittedQIteration
from dhn.aggregator.state import ARBITRAGE_FEATURES
from dhn.clock import QUARTERS_PER_DAY


def mean_of_trees(model, Z: np.ndarray) -> np.ndarray:
    """The prediction of an ExtraTreesRegressor as the mean of its trees summed in their order: bitwise its own
    single-job predict, without sklearn's Parallel (FittedQIteration predicts from several threads at once)."""
    Z32 = np.ascontiguousarray(Z, dtype=np.float32)
    out = np.zeros(Z32.shape[0])
    with config_context(skip_parameter_validation=True, assume_finite=True):
        for t in model.estimators_:
            out += t.predict(Z32, check_input=False)
    out /= len(model.estimators_)
    return out


class Additive:
    """Q(x, u) = V(x) + A(x, u): a state-only ensemble `base` plus the regression `residual` on [x, u] (u last)."""

    def __init__(self, base, residual):
        self.base, self.residual = base, residual

    def predict(self, Z: np.ndarray) -> np.ndarray:
        return mean_of_trees(self.base, Z[:, :-1]) + self.residual.predict(Z)


class PerActionTrees:
    """Regression on [x, u] (u last) as one ensemble per action on x; actions without one: the pooled ensemble."""

    def __init__(self, by_action: dict, pooled):
        self.by_action, self.pooled = by_action, pooled

    def predict(self, Z):
        out = np.empty(Z.shape[0])
        u = Z[:, -1]
        for a in np.unique(u):
            rows = u == a
            m = self.by_action.get(float(a))
            out[rows] = mean_of_trees(m, Z[rows, :-1]) if m is not None else mean_of_trees(self.pooled, Z[rows])
        return out


class PerActionFqi(FittedQIteration):
    """FittedQIteration whose global ensembles are fitted per action (--per-action); the sweep's stay pooled."""

    def fit_forest(self, rs, Z, y):
        n_jobs = self.n_jobs
        if self.baseline_leaf is None:
            return self._per_action(rs, Z, y, n_jobs)
        base = self.extra_trees(rs, Z[:, :-1], y, self.baseline_leaf, n_jobs)
        return Additive(base, self._per_action(rs, Z, y - mean_of_trees(base, Z[:, :-1]), n_jobs))

    def _per_action(self, rs, Z, y, n_jobs):
        pooled = self.extra_trees(rs, Z, y, self.min_samples_leaf, n_jobs)
        by_action = {}
        for a in np.unique(Z[:, -1]):
            rows = Z[:, -1] == a
            if rows.sum() >= 5 * self.min_samples_leaf:
                by_action[float(a)] = self.extra_trees(rs, Z[rows, :-1], y[rows], self.min_samples_leaf, n_jobs)
        return PerActionTrees(by_action, pooled)


class VariantFqi(FqiArbitrage):
    """FqiArbitrage with the variants of the module docstring; with none of them it is FqiArbitrage."""

    def __init__(self, p_max_kw: float, seed: int, random_days: int = 0, tau0: float = 0.5,
                 forecast: bool = False, horizon: int = QUARTERS_PER_DAY, n_actions: int = 12,
                 price_features: bool = False, baseline_leaf: int | None = None, leaf: int | None = None,
                 shaping: bool = False, hold: int = 1, known_cost: bool = False, carry: bool = False,
                 features: tuple[str, ...] = ARBITRAGE_FEATURES, terminal_credit: float = 0.0,
                 rule_days: int = 0, rule_fraction: float = 0.25, day_start_h: int = 0,
                 lam_run_eur_mwh: np.ndarray | None = None, per_action: bool = False):
        fit_kwargs = {}
        if leaf is not None:
            fit_kwargs["min_samples_leaf"] = leaf
        if baseline_leaf is not None:
            fit_kwargs["baseline_leaf"] = baseline_leaf or None
        super().__init__(p_max_kw, seed, n_actions=n_actions, tau0=tau0, fit_kwargs=fit_kwargs, known_cost=known_cost,
                         features=features)
        self.random_days = random_days
        self.price_features = price_features
        self.shaping = shaping
        self.storage_kwh_per_k = (0.0, 0.0)
        self.price_cols = np.zeros((QUARTERS_PER_DAY + 1, 2))
        self.forecast = forecast
        self.horizon = horizon
        self.hold = hold
        self.carry = carry
        self.terminal_credit = float(terminal_credit)
        self.rule_days = int(rule_days)
        self.rule = PriceRankRule(p_max_kw, rule_fraction)
        self.prev_model = None
        self.hold_left, self.held_kw = 0, 0.0
        self.outdoor_fc = np.zeros(QUARTERS_PER_DAY)
        if per_action:
            self.fit_kwargs["estimator"] = PerActionFqi
        self.shift = 4 * int(day_start_h)  # --day-start: the learner's day begins at this quarter-hour
        self.lam_run = None if lam_run_eur_mwh is None else np.asarray(lam_run_eur_mwh, float)
        if self.shift and self.lam_run is None:
            raise ValueError("--day-start needs the run's heat prices")
        if forecast:  # the aggregator's state plus the forecast this controller appends (_x)
            self.tuples = Transitions(self.features + ("outdoor_rest_of_day_c",))

    def _x(self, quarter: int, x: np.ndarray) -> np.ndarray:
        if not self.forecast:
            return x
        rest = self.outdoor_fc[quarter:] if quarter < QUARTERS_PER_DAY else self.outdoor_fc
        return np.r_[x, float(np.mean(rest))]

    @staticmethod
    def _price_table(lam: np.ndarray) -> np.ndarray:
        """Per quarter 0..96: (heat price, share of the remaining quarters that are cheaper); row 96 = row 95."""
        n = len(lam)
        cheaper = np.array([np.mean(lam[k:] < lam[k]) for k in range(n)])
        t = np.column_stack([lam, cheaper])
        return np.r_[t, t[-1:]]

    def _with_prices(self, x: np.ndarray) -> np.ndarray:
        q = np.clip(np.rint(x[:, 0]).astype(int), 0, QUARTERS_PER_DAY)
        return np.column_stack([x, self.price_cols[q]])

    def _storage_fit(self, a: dict) -> tuple[float, float]:
        """k_a, k_e (kWh per K of mean air and of its 6-h EMA) by least squares on the transitions' energy balance,
        heat in = k_a d(air) + k_e d(air_6h) + UA (air - outdoor) + constant."""
        x, xn = a["x"], a["x_next"]
        names = self.tuples.feature_names
        air, out, air6h = (names.index(f) for f in ("mean_air_c", "outdoor_c", "mean_air_ema6h_c"))
        energy_kwh = a["power_kw"] * 0.25
        A = np.column_stack([xn[:, air] - x[:, air], xn[:, air6h] - x[:, air6h], x[:, air] - x[:, out],
                             np.ones(len(x))])
        sol = np.linalg.lstsq(A, energy_kwh, rcond=None)[0]
        self.storage_kwh_per_k = (max(float(sol[0]), 0.0), max(float(sol[1]), 0.0))
        return self.storage_kwh_per_k

    def _stored_kwh(self, z: np.ndarray) -> np.ndarray:
        """Heat stored above 20 C in states z, kWh (k_a, k_e of the last _storage_fit)."""
        names = self.tuples.feature_names
        air, air6h = names.index("mean_air_c"), names.index("mean_air_ema6h_c")
        k_a, k_e = self.storage_kwh_per_k
        return k_a * (z[:, air] - 20.0) + k_e * (z[:, air6h] - 20.0)

    def _fit_midnight_extra(self, lam: np.ndarray, day: int, midnight_cost):
        """The shipped fit (not logged) with each transition into midnight also paying midnight_cost(a, x_next of
        those) EUR, left to the trees: with the known cost rate, part of the rest of the cost."""
        if len(self.tuples) == 0:
            return None
        a = self.tuples.arrays()
        last = np.rint(a["x"][:, 0]).astype(int) == QUARTERS_PER_DAY - 1
        extra = np.zeros(len(last))
        if np.any(last):
            extra[last] = midnight_cost(a, a["x_next"][last])
        model = fit_arbitrage_q(self.actions, a["x"], a["u"], a["power_kw"], a["x_next"], lam,
                                self.seed * 1000 + day, self.known_cost, extra, **self.fit_kwargs)
        return model

    def _fit_terminal_credit(self, lam: np.ndarray, day: int):
        """--terminal-credit F: the transition into midnight is credited F x the heat it leaves stored (k_a, k_e
        refitted daily) at the day's mean heat price, the salvage value the bound gives each day's end."""
        def credit(a, x_midnight):
            self._storage_fit(a)
            return -self.terminal_credit * float(np.mean(lam)) / 1000.0 * self._stored_kwh(x_midnight)

        model = self._fit_midnight_extra(lam, day, credit)
        return None if model is None else self.log_fit(day, model, storage_kwh_per_k=self.storage_kwh_per_k)

    def _shaped(self, a: dict, c: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """c + Phi(x') - Phi(x) (Phi(x') = 0 for the transition into midnight), k_a, k_e refitted."""
        x, xn = a["x"], a["x_next"]
        self._storage_fit(a)
        rest = np.r_[np.cumsum(lam[::-1])[::-1] / np.arange(len(lam), 0, -1), 0.0] / 1000.0  # EUR/kWh, 0 at 96

        def phi(z):
            q = np.clip(np.rint(z[:, 0]).astype(int), 0, QUARTERS_PER_DAY)
            return -rest[q] * self._stored_kwh(z)

        last = np.rint(x[:, 0]).astype(int) == QUARTERS_PER_DAY - 1
        return c + np.where(last, 0.0, phi(xn)) - phi(x)

    def fit(self, lam_eur_mwh: np.ndarray, day: int):
        if self.carry:
            return self._fit_carry(np.asarray(lam_eur_mwh, float), day)
        if self.terminal_credit:
            return self._fit_terminal_credit(np.asarray(lam_eur_mwh, float), day)
        plain = not (self.price_features or self.shaping or self.horizon != QUARTERS_PER_DAY)
        if plain or len(self.tuples) == 0:
            return super().fit(lam_eur_mwh, day)
        a = self.tuples.arrays()
        q = a["x"][:, 0].astype(int)
        c = quarter_cost_eur(a["power_kw"], lam_eur_mwh[q])
        if self.horizon != QUARTERS_PER_DAY:
            return self._fit_two_days(a, q, c, day, np.asarray(lam_eur_mwh, float))
        log = {}
        if self.shaping:
            c = self._shaped(a, c, np.asarray(lam_eur_mwh, float))
            log["storage_kwh_per_k"] = self.storage_kwh_per_k
        X, XN = a["x"], a["x_next"]
        if self.price_features:  # price_cols: set by begin_day from the same prices
            X, XN = self._with_prices(X), self._with_prices(XN)
        if self.known_cost:  # (only with --price-features here) the price as the known rate, as shipped
            return self.log_fit(day, fit_arbitrage_q(self.actions, X, a["u"], a["power_kw"], XN,
                                                      np.asarray(lam_eur_mwh, float), self.seed * 1000 + day,
                                                      True, **self.fit_kwargs))
        return self.fit_model(day, X, a["u"], c, XN, q == QUARTERS_PER_DAY - 1, **log)

    def _fit_carry(self, lam: np.ndarray, day: int):
        """--carry: each midnight transition also pays the value of the state it leaves, min_u Q(x', u) of
        the previous day's fit at quarter 0 minus its mean over those states (a relative value: tomorrow
        is priced like yesterday's fit priced today)."""
        def carried(a, x_midnight):
            if self.prev_model is None:
                return 0.0
            v = self.prev_model.q_values(x_midnight).min(axis=1)
            return v - v.mean()

        model = self._fit_midnight_extra(lam, day, carried)
        if model is not None:
            self.prev_model = self.log_fit(day, model)
        return model

    def _fit_two_days(self, a: dict, q: np.ndarray, c: np.ndarray, day: int, lam: np.ndarray):
        """--horizon: every transition also stands for slice t + 96 of a second day priced like the first."""
        x, xn = a["x"].copy(), a["x_next"].copy()
        xn[:, 0] = x[:, 0] + 1                       # quarter 95 leads to slice 96, not to 0
        again = q < self.horizon - QUARTERS_PER_DAY  # the same transition on the second day
        x2, xn2 = a["x"][again].copy(), a["x_next"][again].copy()
        x2[:, 0] += QUARTERS_PER_DAY
        xn2[:, 0] = x2[:, 0] + 1
        X, XN = np.r_[x, x2], np.r_[xn, xn2]
        kw, measure = dict(self.fit_kwargs, horizon=self.horizon), None
        if self.known_cost:  # the second day's quarters priced like the first's
            kw["cost_rate"] = quarter_cost_eur(1.0, np.r_[lam, lam][:self.horizon])
            measure = np.r_[a["power_kw"], a["power_kw"][again]]
        return self.fit_model(day, X, np.r_[a["u"], a["u"][again]], np.r_[c, c[again]], XN,
                               X[:, 0] >= self.horizon - 1, fit_kwargs=kw, cost_measure=measure)

    def _shifted(self, x: np.ndarray) -> np.ndarray:
        """x with its quarter-hour counted from the learner's day start (--day-start)."""
        if not self.shift:
            return x
        x = np.array(x, dtype=float)
        x[0] = (np.rint(x[0]) - self.shift) % QUARTERS_PER_DAY
        return x

    def _begin_shifted_day(self) -> None:
        """--day-start: the daily refit at the learner's day start, on the next 24 h's prices."""
        r0 = self.day * QUARTERS_PER_DAY + self.shift
        lam = self.lam_run[r0:r0 + QUARTERS_PER_DAY]
        if len(lam) < QUARTERS_PER_DAY:
            raise ValueError("--day-start: the run's heat prices end before the learner's last day")
        self.model = self.fit(lam, self.day)
        if self.model is not None:
            self.tau = 0.0 if self.greedy else self._temperature()

    def _temperature(self) -> float:
        """The Boltzmann temperature of today's fit: harmonic cooling restarted after the warm-up days."""
        warmup = self.random_days + self.rule_days
        return harmonic_temperature(max(self.day - warmup, 0), self.tau0) * self.model.q_spread_

    def begin_day(self, ctx, x_day) -> None:
        self.outdoor_fc = np.asarray(ctx.outdoor_c, dtype=float)
        self.hold_left = 0
        if self.shift:
            r0 = ctx.day * QUARTERS_PER_DAY
            if not np.allclose(self.lam_run[r0:r0 + QUARTERS_PER_DAY], ctx.lam_eur_mwh):
                raise ValueError("--day-start: the run's heat prices differ from the day's")
            self.day, self.lam = ctx.day, ctx.lam_eur_mwh  # the fit waits for the learner's day start
            return
        if self.price_features:
            self.price_cols = self._price_table(np.asarray(ctx.lam_eur_mwh, float))
        super().begin_day(ctx, x_day)
        self.rule.begin_day(ctx, x_day)
        if self.model is not None and not self.greedy and (self.random_days or self.rule_days or self.tau0 != 0.5):
            self.tau = self._temperature()

    def setpoint_kw(self, quarter: int, x: np.ndarray) -> float:
        if self.shift:
            if quarter == self.shift:
                self._begin_shifted_day()
            x = self._shifted(x)
        if self.day < self.random_days and not self.greedy:
            return float(self.rng.choice(self.actions))
        if self.day < self.random_days + self.rule_days and not self.greedy:
            return self.rule.setpoint_kw(quarter, x)  # --rule-days: the price-rank rule acts, FQI records
        if self.hold_left > 0 and not self.greedy:
            self.hold_left -= 1
            return self.held_kw
        xd = self._x(quarter, x)
        if self.price_features:
            xd = self._with_prices(xd[None, :])[0]
        u = super().setpoint_kw(quarter, xd)
        if self.hold > 1 and not self.greedy and self.model is not None \
                and u != float(self.model.greedy(xd[None, :])[0]):
            self.held_kw, self.hold_left = u, self.hold - 1  # an exploring action is kept for `hold` quarters
        return u

    def end_quarter(self, quarter: int, x, u, power_kw: float, x_next) -> None:
        x, x_next = self._shifted(x), self._shifted(x_next)
        super().end_quarter(quarter, self._x(quarter, x), u, power_kw, self._x(quarter + 1, x_next))


class PriceRankRule(DefaultController):
    """Full power in the day's cheapest-heat `fraction` of the quarter-hours, zero otherwise."""

    name = "fqi"
    uses_market = True

    def __init__(self, p_max_kw: float, fraction: float):
        self.p_max_kw = p_max_kw
        self.fraction = fraction
        self.cheap = np.zeros(QUARTERS_PER_DAY, bool)

    def begin_day(self, ctx, x_day) -> None:
        order = np.argsort(np.asarray(ctx.lam_eur_mwh), kind="stable")
        self.cheap = np.zeros(QUARTERS_PER_DAY, bool)
        self.cheap[order[:int(round(self.fraction * QUARTERS_PER_DAY))]] = True

    def setpoint_kw(self, quarter: int, x: np.ndarray) -> float:
        return self.p_max_kw if self.cheap[quarter] else 0.0

