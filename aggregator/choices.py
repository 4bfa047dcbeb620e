"""The names a run chooses among: controllers, objectives and peak-policy forms (light: the CLI's choices)."""
from __future__ import annotations

CONTROLLER_NAMES = ("default", "random", "rule", "fqi", "fqi-paper", "lmpc")
"""`--controller`: the shipped controllers (any other name: a user's, aggregator.plugins)."""
FQI_PAPER = "fqi-paper"
"""The paper's configuration of the fitted-Q learner (aggregator.fqi_paper, docs/FQI.md)."""
FQI_CONTROLLERS = ("fqi", FQI_PAPER)
"""The fitted-Q learners: a run of one writes its four-tuples to tuples.npz."""
OBJECTIVES = ("arbitrage", "peak")
"""`--objective`: energy arbitrage on the day-ahead price, or the daily peak of the CHP's heat."""
PEAK_POLICIES = ("daily", "quarter")
"""`--peak-policy`: the paper's one power level per day (controllers.FqiPeak), or one per quarter-hour."""
DEFAULT_PEAK_POLICY = "quarter"
"""The better-measured form over 3 seeds of 80 days (docs/RESULTS.md, peak shaving)."""
FIXED_PEAK_POLICY = {FQI_PAPER: "daily"}
"""Controllers whose peak learner has one form whatever `--peak-policy` says (the paper's: one level a day)."""


def peak_policy_of(controller: str, peak_policy: str | None) -> str | None:
    """The peak-policy form a run of `controller` learns with `--peak-policy` `peak_policy`."""
    return FIXED_PEAK_POLICY.get(controller, peak_policy)
