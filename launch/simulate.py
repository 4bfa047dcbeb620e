"""`dhn simulate`: run the chosen controller (and its yardsticks) in-process and write the run folder."""
from __future__ import annotations

import datetime as dt
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dhn.aggregator.controllers import QUARTERS_PER_DAY, DefaultController, FqiArbitrage, FqiPeak, RandomController
from dhn.aggregator.costs import thermal_price_eur_mwh
from dhn.progress import Progress
from dhn.launch.inprocess import ArmResult, run_arm
from dhn.launch.summary import daily_rows, write_run
from dhn.plant_sim.catalog import load_data_and_scenario
from dhn.plant_sim.plant import Plant
from dhn.plant_sim.scenario import Scenario

CONTROL_DT_S = 900


class InputError(ValueError):
    """Bad command-line input or file; the message names the option, file or field."""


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


def prepare(cfg: RunConfig):
    """Load data and scenario and check the run fits the data. Raises DataError/ScenarioError/InputError."""
    if cfg.days < 1:
        raise InputError("--days: must be >= 1")
    if cfg.controller not in ("default", "random", "fqi"):
        raise InputError(f"--controller: unknown controller {cfg.controller!r}")
    if cfg.objective not in ("arbitrage", "peak"):
        raise InputError(f"--objective: unknown objective {cfg.objective!r}")
    if cfg.plant_dt_s > 60 or 900 % cfg.plant_dt_s:
        raise InputError("--plant-dt: must divide 900 s and be at most 60 s")
    if cfg.dispatch_dt_s > 60 or cfg.dispatch_dt_s % cfg.plant_dt_s or 900 % cfg.dispatch_dt_s:
        raise InputError("--dispatch-dt: must be a multiple of the plant step, divide 900 s and be at most 60 s")
    inputs, scenario = load_data_and_scenario(cfg.data, cfg.scenario, cfg.buildings)
    start_row = inputs.row_of(cfg.start)
    if inputs.days_available(cfg.start) < cfg.days:
        raise InputError(f"--days: the data ({inputs.source}) holds only {inputs.days_available(cfg.start)} days "
                         f"from {cfg.start.isoformat()}")
    return inputs, scenario, start_row


def make_controller(name: str, objective: str, scenario: Scenario, seed: int):
    p_max = scenario.chp.max_thermal_kw
    if name == "default":
        return DefaultController()
    if name == "random":
        return RandomController(seed)
    if objective == "peak":
        return FqiPeak(p_max, seed)
    return FqiArbitrage(p_max, seed)


def simulate_arm(name: str, cfg: RunConfig, scenario: Scenario, inputs, start_row: int,
                 bar: Progress | None = None, offset: int = 0) -> tuple[ArmResult, object]:
    """One arm in-process on a fresh plant: (its results, its controller); "mpc" is the perfect-foresight MPC."""
    plant = Plant(scenario, inputs, start_row, seed=cfg.seed, dt_s=cfg.plant_dt_s)
    if name == "mpc":
        from dhn.aggregator.mpc import MpcController
        ctl = MpcController.for_plant(plant, inputs)
    else:
        ctl = make_controller(name, cfg.objective, scenario, cfg.seed)
    return run_arm(plant, ctl, cfg.days, cfg.dispatch_dt_s, bar, offset), ctl


def arm_names(cfg: RunConfig) -> list[str]:
    if cfg.controller != "fqi":
        return [cfg.controller]
    arms = ["default"]
    if cfg.objective == "arbitrage" and cfg.mpc:
        arms.append("mpc")
    return arms + ["fqi"]


def simulate(cfg: RunConfig) -> dict:
    """Run every arm, compute daily metrics, write the run folder; return the summary."""
    t0 = time.monotonic()
    inputs, scenario, start_row = prepare(cfg)
    names = arm_names(cfg)
    nq = cfg.days * QUARTERS_PER_DAY
    bar = Progress(nq * len(names), f"simulate {'+'.join(names)}", enabled=cfg.progress)
    arms = {}
    controllers = {}
    for i, name in enumerate(names):
        arms[name], controllers[name] = simulate_arm(name, cfg, scenario, inputs, start_row, bar, i * nq)
    bar.close()
    sl = slice(start_row, start_row + nq)
    lam = thermal_price_eur_mwh(inputs.price_eur_mwh[sl], scenario.chp.gas_eur_mwh, scenario.chp.eta, scenario.chp.phi)
    main = arms[names[-1]]
    daily = daily_rows(main, cfg.start, cfg.days, lam, np.asarray(inputs.outdoor_c[sl]),
                       baseline=arms["default"] if cfg.controller == "fqi" else None,
                       mpc=arms.get("mpc"), p_max_kw=scenario.chp.max_thermal_kw)
    summary = run_summary(cfg, "inprocess", scenario, inputs, names, arms, daily, time.monotonic() - t0,
                          agent_processes=0)
    extra = {"price_eur_mwh": np.asarray(inputs.price_eur_mwh[sl]), "lambda_eur_mwh": lam,
             "outdoor_c": np.asarray(inputs.outdoor_c[sl])}
    write_run(cfg.out, summary, arms, main.tuples if cfg.controller == "fqi" else None, extra)
    return summary


def run_summary(cfg: RunConfig, mode: str, scenario: Scenario, inputs, names: list[str], arms: dict,
                daily: list[dict], wall_time_s: float, agent_processes: int, **more) -> dict:
    """summary.json of a run (CONTRACTS.md keys first, then the extras), for `simulate` and `swarm`."""
    main = arms[names[-1]]
    return {
        "schema": 1, "mode": mode, "controller": cfg.controller, "objective": cfg.objective,
        "start": cfg.start.isoformat(), "days": cfg.days, "buildings": scenario.n_buildings, "seed": cfg.seed,
        "plant_dt_s": cfg.plant_dt_s, "dispatch_dt_s": cfg.dispatch_dt_s, "control_dt_s": CONTROL_DT_S,
        "sim_steps": sum(a.sim_steps for a in arms.values()), "wall_time_s": wall_time_s,
        "agent_processes": agent_processes,
        "energy_balance_rel_error": max(a.balance_rel_error for a in arms.values()),
        "data_source": inputs.source, "scenario": scenario.name,
        "network": {"total_length_m": scenario.total_length_m, "pipes": len(scenario.pipes),
                    "dn_range": [min(p.kind.dn for p in scenario.pipes), max(p.kind.dn for p in scenario.pipes)],
                    "chp_max_kw": scenario.chp.max_thermal_kw},
        "constraints": {name: {k: a.meters[k] for k in ("steps", "steps_velocity_violation", "steps_head_violation",
                                                          "steps_chp_saturated", "max_velocity_ratio",
                                                          "max_pump_head_kpa")} for name, a in arms.items()},
        "arms": names,
        "fit_log": main.fit_log,
        **more,
        "daily": daily,
    }
