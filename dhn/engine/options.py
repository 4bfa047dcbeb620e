"""The options of a run (`dhn simulate`, `dhn swarm`, each cell of `dhn sweep`) and the RunConfig they give."""
from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

from dhn.aggregator.choices import CONTROLLER_NAMES, OBJECTIVES, PEAK_POLICIES
from dhn.args import band_arg, date_arg
from dhn.engine.config import InputError, RunConfig


def run_physics(a) -> dict:
    """RunConfig's heating, band and bound options from the parsed command line (absent: its defaults)."""
    out = {}
    if getattr(a, "heating", None) is not None:
        out["heating"] = a.heating
    if getattr(a, "band", None) is not None:
        out["band_c"] = a.band
    if getattr(a, "no_bound", False):
        out["bound"] = False
    if getattr(a, "bound_replay", False):
        out["bound_replay"] = True
    return out


def run_world(a) -> dict:
    """RunConfig's world and its pieces from the parsed command line (absent: RunConfig's defaults, the ideal world).
    `--sensor-noise` must be a number (InputError naming it); the values are checked by engine.config.resolve_world."""
    out = {}
    if getattr(a, "world", None) is not None:
        out["world"] = a.world
    if getattr(a, "forecast", None) is not None:
        out["forecast"] = a.forecast
    if getattr(a, "sensor_noise", None) is not None:
        try:
            out["sensor_noise_k"] = float(a.sensor_noise)
        except ValueError:
            raise InputError(f"--sensor-noise {a.sensor_noise!r}: expected a standard deviation in K >= 0") from None
    if getattr(a, "gains", None) is not None:
        out["gains"] = a.gains
    return out


def add_run_options(p: argparse.ArgumentParser, out_required: bool = True) -> None:
    """The options every run takes, added to parser P (`dhn simulate`'s, `dhn swarm`'s)."""
    p.add_argument("--controller", default="default",
                   metavar="{" + ",".join(CONTROLLER_NAMES) + ",PACKAGE.MODULE:CLASS}",
                   help="a shipped controller, a class of yours PACKAGE.MODULE:CLASS, or the name of an entry point "
                        "of group dhn.controllers (docs/INTERFACES.md, 'Your own controller')")
    p.add_argument("--objective", choices=OBJECTIVES, default="arbitrage")
    p.add_argument("--days", type=int, default=1)
    p.add_argument("--start", type=date_arg, default=dt.date(2014, 1, 1))
    p.add_argument("--buildings", type=int, default=None, help="buildings in the 4-street layout (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data", type=Path, default=None, help="folder laid out like shared/data/belgium-2014")
    p.add_argument("--scenario", type=Path, default=None, help="scenario TOML file")
    p.add_argument("--plant-dt", type=float, default=60.0, help="plant step, s (<= 60)")
    p.add_argument("--dispatch-dt", type=float, default=60.0, help="dispatch interval, s (<= 60)")
    p.add_argument("--no-mpc", action="store_true", help="skip the perfect-foresight MPC yardstick")
    p.add_argument("--no-lmpc", action="store_true",
                   help="arbitrage runs of fqi or your class: skip the model-based learner's arm "
                        "(aggregator/learned_mpc.py)")
    p.add_argument("--heating", choices=("radiator", "floor"), default=None,
                   help="the buildings' heating system (default: the scenario's, radiators)")
    p.add_argument("--band", type=band_arg, default=None, metavar="LO,HI",
                   help="comfort band in C of the agents, the bound and every comfort figure (default 19.5,20.5)")
    p.add_argument("--no-bound", action="store_true",
                   help="runs of fqi, lmpc or your class: skip the per-building perfect-foresight bound")
    p.add_argument("--bound-replay", action="store_true",
                   help="arbitrage runs with the bound: replay its heat schedule on the plant (one more plant run)")
    p.add_argument("--peak-policy", choices=PEAK_POLICIES, default=None,
                   help="peak objective: one power level per day (the paper's) or per quarter-hour "
                        "(default: quarter, the better measured; aggregator/peak.py)")
    p.add_argument("--world", default=None, metavar="ideal|realistic",
                   help="ideal: the paper's world (default); realistic: realistic:medium forecasts, the mixed building "
                        "stock, 0.2 K sensor noise and stochastic internal gains (dhn.plant_sim.world)")
    p.add_argument("--forecast", default=None, metavar="perfect|persistence|realistic[:LEVEL]",
                   help="the controllers' weather forecasts, LEVEL low|medium|high (default: the world's; "
                        "docs/FORECASTS.md)")
    p.add_argument("--sensor-noise", default=None, metavar="K",
                   help="standard deviation of the temperature sensors' error, K >= 0 (default: the world's)")
    p.add_argument("--gains", default=None, metavar="fixed|stochastic",
                   help="the buildings' internal gains (default: the world's)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=Path, required=out_required)


def peak_policy(a) -> dict:
    """RunConfig's peak_policy from --peak-policy (absent: RunConfig's default)."""
    return {} if getattr(a, "peak_policy", None) is None else {"peak_policy": a.peak_policy}


def run_config(a) -> RunConfig:
    """`dhn simulate`'s RunConfig from its parsed options (`dhn sweep` builds each cell's the same way)."""
    return RunConfig(controller=a.controller, objective=a.objective, days=a.days, start=a.start, out=a.out,
                     buildings=a.buildings, seed=a.seed, data=a.data, scenario=a.scenario, plant_dt_s=a.plant_dt,
                     dispatch_dt_s=a.dispatch_dt, progress=not a.quiet, mpc=not a.no_mpc,
                     lmpc=not a.no_lmpc, **run_physics(a), **peak_policy(a), **run_world(a))


def simulate_parser() -> argparse.ArgumentParser:
    """`dhn simulate`'s own argument parser (the sweep accepts and refuses exactly what it does)."""
    p = argparse.ArgumentParser(prog="dhn simulate", add_help=False)
    add_run_options(p)
    return p
