"""`--controller fqi-paper`: the model-free learner in the configuration closest to Claessens et al.'s paper.

A preset of the shipped learners, not a learner of its own: arbitrage is controllers.FqiArbitrage with the
paper's state (eq. state: mean air, outdoor, supply and return temperature, and the quarter-hour) and
Algorithm 1 as written (Q_0 = 0, then Q-iterations of one extremely-randomized-trees regression on (x, u),
no known-price term and no state-only baseline); peak shaving is controllers.FqiPeak, the paper's one power
level a day on (initial mean air, expected mean outdoor temperature). Settings the paper does not state are
today's fqi's. docs/FQI.md tabulates every setting with the paper's section or equation.
"""
from __future__ import annotations

from dhn.aggregator.choices import FQI_PAPER
from dhn.aggregator.controllers import ARBITRAGE_FIT_KWARGS, ARBITRAGE_TAU0, PEAK_FIT_KWARGS, FqiArbitrage, FqiPeak
from dhn.aggregator.state import BASE_FEATURES
from dhn.clock import QUARTERS_PER_DAY

PAPER_FEATURES = BASE_FEATURES
"""eq. state x_t = (<T_a>, T_out, T_s, T_r) with the time information X_t (the quarter-hour) first."""
PAPER_N_ACTIONS = 12
"""CHP thermal power levels in [0, P_max]: the paper does not state how many; today's fqi's 12."""
PAPER_TAU0 = ARBITRAGE_TAU0
"""Initial Boltzmann temperature relative to the Q spread, cooled as tau0 / (day + 1): not stated; fqi's."""
PAPER_KNOWN_COST = False
"""Algorithm 1 regresses the whole target c + min Q; fqi's known price term (cost_rate) is not the paper's."""
PAPER_FIT_KWARGS = dict(
    strategy="full",                    # Algorithm 1 as written (fqi: the backward sweep)
    n_iterations=QUARTERS_PER_DAY,      # "until satisfactory": one per stage of the 96-quarter horizon
    horizon=QUARTERS_PER_DAY, time_feature=0,
    n_estimators=ARBITRAGE_FIT_KWARGS["n_estimators"],          # not stated: fqi's
    min_samples_leaf=ARBITRAGE_FIT_KWARGS["min_samples_leaf"],  # not stated: fqi's
    max_features=None,                  # not stated: fqi's (all features, Geurts et al.'s K = n)
    baseline_leaf=None,                 # one regression on (x, u) (fqi: Q = V(x) + A(x, u))
    gamma=1.0,                          # eq. rewardf: the undiscounted T-stage sum
    n_jobs=ARBITRAGE_FIT_KWARGS["n_jobs"],
)
"""The arbitrage learner's daily fit (over controllers.ARBITRAGE_FIT_KWARGS: every key of it is set here)."""
PAPER_PEAK_N_ACTIONS = 23
"""Peak shaving: daily power levels in [0, P_max] (not stated; fqi --peak-policy daily's)."""
PAPER_PEAK_TAU0 = 0.5
"""Peak shaving: initial relative Boltzmann temperature (not stated; fqi --peak-policy daily's)."""
PAPER_PEAK_RANDOM_DAYS = 7
"""Peak shaving: days of uniformly random levels before the Boltzmann choice (not stated; fqi daily's)."""
PAPER_PEAK_FIT_KWARGS = dict(PEAK_FIT_KWARGS, max_features=None, gamma=1.0)
"""Peak shaving: one regression of the day's peak on (x_day, u), every day an episode of its own."""


class FqiPaperArbitrage(FqiArbitrage):
    """FqiArbitrage on the paper's state with Algorithm 1 as written (module docstring, docs/FQI.md)."""

    name = FQI_PAPER

    def __init__(self, p_max_kw: float, seed: int):
        super().__init__(p_max_kw, seed, n_actions=PAPER_N_ACTIONS, tau0=PAPER_TAU0, fit_kwargs=PAPER_FIT_KWARGS,
                         known_cost=PAPER_KNOWN_COST, features=PAPER_FEATURES)


class FqiPaperPeak(FqiPeak):
    """FqiPeak, the paper's one decision a day, under the arm name fqi-paper."""

    name = FQI_PAPER

    def __init__(self, p_max_kw: float, seed: int):
        super().__init__(p_max_kw, seed, n_actions=PAPER_PEAK_N_ACTIONS, tau0=PAPER_PEAK_TAU0,
                         fit_kwargs=PAPER_PEAK_FIT_KWARGS, random_days=PAPER_PEAK_RANDOM_DAYS)


def make_fqi_paper(objective: str, p_max_kw: float, seed: int) -> FqiPaperArbitrage | FqiPaperPeak:
    """The paper's learner for `objective` ("peak": always the daily form, whatever --peak-policy says)."""
    return FqiPaperPeak(p_max_kw, seed) if objective == "peak" else FqiPaperArbitrage(p_max_kw, seed)
