"""A run's configuration (`RunConfig`) and the error its checks raise; light to import."""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from dhn.aggregator.choices import DEFAULT_PEAK_POLICY
from dhn.errors import DhnError
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C
from dhn.plant_sim.forecast import ForecastError
from dhn.plant_sim.world import Information, WorldError, resolve_information


class InputError(DhnError, ValueError):
    """Bad command-line input or file; the message names the option, file or field."""


BASELINE_CONTROLLERS = ("default", "rule", "random")
"""Controllers that are run alone; every other one (fqi, lmpc, a user's class) is measured against the
yardstick arms and the bound in the same run (`compared`)."""


def compared(controller: str) -> bool:
    """True when a run of `controller` also runs the yardstick arms (default, rule, the perfect-foresight MPC,
    lmpc) and the per-building bound, as `--controller fqi` always has."""
    return controller not in BASELINE_CONTROLLERS


@dataclass
class RunConfig:
    controller: str
    objective: str
    days: int
    start: dt.date
    out: Path
    buildings: int | None = None
    seed: int = 0
    data: Path | None = None
    scenario: Path | None = None
    plant_dt_s: float = 60.0
    dispatch_dt_s: float = 60.0
    progress: bool = True
    mpc: bool = True
    band_c: tuple[float, float] = (COMFORT_MIN_C, COMFORT_MAX_C)
    """The comfort band (lo, hi) C of the agents, the MPC, the bound and every comfort figure (`--band`)."""
    heating: str | None = None
    """The buildings' heating system, "radiator" or "floor" (`--heating`); None: the scenario's."""
    rule: bool = True
    """Compared runs (`compared`): also simulate the rule-based baseline (aggregator.rule)."""
    lmpc: bool = True
    """Compared arbitrage runs of another controller: also simulate the model-based learner (aggregator.learned_mpc)."""
    bound: bool = True
    """Compared runs: also solve the per-building perfect-foresight bound (aggregator.bound, engine.yardsticks)."""
    bound_matched: bool = True
    """... and its comfort-matched variants (the frontier, each arm's bound_share at its own comfort)."""
    bound_replay: bool = False
    """... and replay the bound's heat schedule on the real plant (one more plant run)."""
    peak_policy: str = DEFAULT_PEAK_POLICY   # peak objective: "daily" (the paper's) or "quarter" (aggregator.peak)
    world: str = "ideal"
    """`--world`: "ideal" (the paper's) or "realistic"; resolved with the pieces below by `resolve_world`."""
    forecast: str | None = None
    """`--forecast` perfect | persistence | realistic[:LEVEL]; None: the world's."""
    sensor_noise_k: float | None = None
    """`--sensor-noise`: standard deviation of the sensors' error, K; None: the world's."""
    gains: str | None = None
    """`--gains` fixed | stochastic; None: the world's."""
    stock: str | None = None
    """The building stock, "mixed" (dhn.plant_sim.stock); None: the world's (realistic: mixed, ideal: as loaded)."""


def resolve_world(cfg: RunConfig) -> Information:
    """The run's effective world (dhn.plant_sim.world): its forecasts, stock, sensor noise and gains, each the
    explicit option or the world's. InputError naming the option on a bad value."""
    try:
        return resolve_information(cfg.world, cfg.forecast, cfg.sensor_noise_k, cfg.gains, cfg.stock)
    except (WorldError, ForecastError) as e:
        raise InputError(str(e)) from None
