"""The controller a run names (--controller, --objective, --peak-policy), for dhn simulate and the aggregator node.

One place, in the aggregator layer, so that the swarm's aggregator builds exactly the controller the
in-process runner builds without importing the launcher. Names other than the shipped ones are a user's
controllers (aggregator.plugins).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from dhn.aggregator.choices import CONTROLLER_NAMES, DEFAULT_PEAK_POLICY, FQI_PAPER
from dhn.aggregator.controllers import DefaultController, FqiArbitrage, FqiPeak, RandomController
from dhn.aggregator.fqi_paper import make_fqi_paper
from dhn.aggregator.learned_mpc import LearnedMpcController
from dhn.aggregator.mpc import DEFAULT_BAND_C
from dhn.aggregator.peak import FqiPeakQuarter
from dhn.aggregator.plugins import make_user_controller
from dhn.aggregator.rule import RuleController

if TYPE_CHECKING:
    from dhn.plant_sim.data import InputSeries
    from dhn.plant_sim.scenario import Scenario


def make_controller(name: str, objective: str, scenario: Scenario, seed: int,
                    peak_policy: str | None = DEFAULT_PEAK_POLICY, *, inputs: InputSeries | None = None,
                    start_row: int | None = None, band_c: tuple[float, float] | None = None):
    """The controller `name` for `objective`; peak objective: `peak_policy` "daily" or "quarter" (None: the default).
    "lmpc" (the learned-model MPC) takes the run's `inputs`, `start_row` and comfort band `band_c` (None: the
    default band); "fqi-paper" is the paper's configuration of the learner (aggregator.fqi_paper); a name
    that is not a shipped one is a user's controller (aggregator.plugins)."""
    p_max = scenario.chp.max_thermal_kw
    peak_policy = peak_policy or DEFAULT_PEAK_POLICY
    if name == "lmpc":
        return learned_mpc_controller(scenario, inputs, start_row, band_c)
    if name not in CONTROLLER_NAMES:
        return make_user_controller(name, p_max, seed, objective)
    if name == "default":
        return DefaultController()
    if name == "random":
        return RandomController(seed)
    if name == "rule":
        return RuleController(p_max, objective)
    if name == FQI_PAPER:
        return make_fqi_paper(objective, p_max, seed)
    if objective == "peak":
        return FqiPeakQuarter(p_max, seed) if peak_policy == "quarter" else FqiPeak(p_max, seed)
    return FqiArbitrage(p_max, seed)


@dataclass(frozen=True)
class RunSite:
    """What LearnedMpcController.for_plant may read of a plant, without building one: its scenario (the CHP)
    and the data row it starts at."""

    scenario: Scenario
    start_row: int | None = None


def learned_mpc_controller(scenario: Scenario, inputs: InputSeries | None = None, start_row: int | None = None,
                           band_c: tuple[float, float] | None = None) -> LearnedMpcController:
    """The learned-model MPC of a run, as engine.simulate.simulate_arm builds it from the run's fresh plant
    (band_c None: the default band)."""
    band = DEFAULT_BAND_C if band_c is None else (float(band_c[0]), float(band_c[1]))
    return LearnedMpcController.for_plant(RunSite(scenario, start_row), inputs, band_c=band)
