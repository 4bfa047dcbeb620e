"""`dhn simulate`: run the chosen controller (and its yardsticks) in-process and write the run folder."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dhn.aggregator.choices import FQI_CONTROLLERS, PEAK_POLICIES, peak_policy_of
from dhn.aggregator.controllers import QUARTERS_PER_DAY
from dhn.aggregator.costs import thermal_price_eur_mwh
from dhn.aggregator.factory import make_controller  # noqa: F401 (dhn.engine.simulate.make_controller)
from dhn.aggregator.learned_mpc import LearnedMpcController
from dhn.aggregator.mpc import MpcController, PeakMpcController
from dhn.aggregator.plugins import ControllerError, check_controller
from dhn.clock import QUARTER_S
from dhn.engine.config import InputError, RunConfig, compared, resolve_world  # noqa: F401 (dhn.engine.simulate.InputError)
from dhn.engine.inprocess import ArmResult, run_arm
from dhn.engine.summary import TRUE_STATE_ARMS, daily_rows, information_table, write_run
from dhn.engine.yardsticks import MidnightStates, run_yardsticks
from dhn.plant_sim.catalog import load_data_and_scenario
from dhn.plant_sim.gains import make_gains
from dhn.plant_sim.plant import Plant
from dhn.plant_sim.scenario import Scenario, ScenarioError, with_heating_system
from dhn.plant_sim.sensors import make_sensor
from dhn.plant_sim.world import WorldError, forecast_provider, perfect_provider, with_building_stock
from dhn.progress import Progress

CONTROL_DT_S = int(QUARTER_S)


def prepare(cfg: RunConfig):
    """Load data and scenario and check the run fits the data. Raises DataError/ScenarioError/InputError."""
    if cfg.days < 1:
        raise InputError("--days: must be >= 1")
    try:
        check_controller(cfg.controller, cfg.objective)   # a user's class: imported and checked (aggregator.plugins)
    except ControllerError as e:
        raise InputError(str(e)) from None
    if cfg.objective not in ("arbitrage", "peak"):
        raise InputError(f"--objective: unknown objective {cfg.objective!r}")
    if cfg.peak_policy not in PEAK_POLICIES:
        raise InputError(f"--peak-policy: unknown policy form {cfg.peak_policy!r} (one of {', '.join(PEAK_POLICIES)})")
    if cfg.plant_dt_s > 60 or 900 % cfg.plant_dt_s:
        raise InputError("--plant-dt: must divide 900 s and be at most 60 s")
    if cfg.dispatch_dt_s > 60 or cfg.dispatch_dt_s % cfg.plant_dt_s or 900 % cfg.dispatch_dt_s:
        raise InputError("--dispatch-dt: must be a multiple of the plant step, divide 900 s and be at most 60 s")
    lo, hi = cfg.band_c
    if not (0.0 < lo < hi < 40.0):
        raise InputError(f"--band: expected LO,HI in C with 0 < LO < HI < 40, got {lo},{hi}")
    info = resolve_world(cfg)
    inputs, scenario = load_data_and_scenario(cfg.data, cfg.scenario, cfg.buildings)
    try:
        scenario = with_building_stock(with_heating_system(scenario, cfg.heating), info.stock, cfg.seed, cfg.data)
    except (ScenarioError, WorldError) as e:
        raise InputError(str(e)) from None
    start_row = inputs.row_of(cfg.start)
    if inputs.days_available(cfg.start) < cfg.days:
        raise InputError(f"--days: the data ({inputs.source}) holds only {inputs.days_available(cfg.start)} days "
                         f"from {cfg.start.isoformat()}")
    return inputs, scenario, start_row


def simulate_arm(name: str, cfg: RunConfig, scenario: Scenario, inputs, start_row: int,
                 bar: Progress | None = None, offset: int = 0) -> tuple[ArmResult, object]:
    """One arm in-process on a fresh plant: (its results, its controller); "mpc" is the perfect-foresight MPC
    of the run's objective (aggregator.mpc: least cost, or least daily peak); "lmpc" the model-based learner
    (aggregator.learned_mpc). The yardsticks (TRUE_STATE_ARMS) get perfect forecasts, every other arm the run's."""
    plant = make_plant(cfg, scenario, inputs, start_row, true_states=name in TRUE_STATE_ARMS)
    if name == "lmpc":
        ctl = LearnedMpcController.for_plant(plant, band_c=cfg.band_c)
    elif name == "mpc":
        mpc_class = PeakMpcController if cfg.objective == "peak" else MpcController
        ctl = mpc_class.for_plant(plant, inputs, band_c=cfg.band_c)
    elif name == "default" and compared(cfg.controller) and cfg.bound:
        ctl = MidnightStates(plant)   # the default, recording the midnight states the bound starts from
    else:
        ctl = make_controller(name, cfg.objective, scenario, cfg.seed, cfg.peak_policy)
    forecasts = perfect_provider(inputs) if name in TRUE_STATE_ARMS else \
        forecast_provider(resolve_world(cfg), inputs, cfg.seed)
    return run_arm(plant, ctl, cfg.days, cfg.dispatch_dt_s, bar, offset, forecasts=forecasts), ctl


def make_plant(cfg: RunConfig, scenario: Scenario, inputs, start_row: int, true_states: bool = False) -> Plant:
    """A fresh plant of this run: the world's sensors and internal gains (dhn.plant_sim.sensors, .gains; the ideal
    world: exact sensors and the repeating gains), carrying the run's comfort band (read by the agents and the
    recorder). `true_states`: exact sensors whatever the world (a yardstick's plant)."""
    info = resolve_world(cfg)
    plant = Plant(scenario, inputs, start_row, seed=cfg.seed, dt_s=cfg.plant_dt_s,
                  sensor=None if true_states else make_sensor(info.sensor_noise_k, cfg.seed),
                  gains=make_gains(info.gains, scenario.n_buildings, cfg.seed))
    plant.band_c = (float(cfg.band_c[0]), float(cfg.band_c[1]))
    return plant


def arm_names(cfg: RunConfig) -> list[str]:
    """The arms a run simulates, the run's own controller last: a baseline alone, any other controller after
    the default, the rule, the perfect-foresight MPC and (arbitrage) lmpc, as far as they are not switched off."""
    if not compared(cfg.controller):
        return [cfg.controller]
    arms = ["default"]
    if cfg.rule:
        arms.append("rule")
    if cfg.mpc:
        arms.append("mpc")
    if cfg.lmpc and cfg.objective == "arbitrage" and cfg.controller != "lmpc":
        arms.append("lmpc")
    return arms + [cfg.controller]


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
                       baseline=arms["default"] if compared(cfg.controller) else None,
                       mpc=arms.get("mpc"), p_max_kw=scenario.chp.max_thermal_kw, band_c=cfg.band_c)
    more = run_yardsticks(cfg, scenario, inputs, start_row, arms, controllers, daily, lam, make_plant)
    summary = run_summary(cfg, "inprocess", scenario, inputs, names, arms, daily, time.monotonic() - t0,
                          agent_processes=0, **more)
    extra = {"price_eur_mwh": np.asarray(inputs.price_eur_mwh[sl]), "lambda_eur_mwh": lam,
             "outdoor_c": np.asarray(inputs.outdoor_c[sl])}
    write_run(cfg.out, summary, arms, main.tuples if cfg.controller in FQI_CONTROLLERS else None, extra)
    return summary


def run_summary(cfg: RunConfig, mode: str, scenario: Scenario, inputs, names: list[str], arms: dict,
                daily: list[dict], wall_time_s: float, agent_processes: int, **more) -> dict:
    """summary.json of a run (docs/INTERFACES.md keys first, then the extras), for `simulate` and `swarm`."""
    main = arms[names[-1]]
    return {
        "schema": 1, "mode": mode, "controller": cfg.controller, "objective": cfg.objective,
        "start": cfg.start.isoformat(), "days": cfg.days, "buildings": scenario.n_buildings, "seed": cfg.seed,
        "plant_dt_s": cfg.plant_dt_s, "dispatch_dt_s": cfg.dispatch_dt_s, "control_dt_s": CONTROL_DT_S,
        "sim_steps": sum(a.sim_steps for a in arms.values()), "wall_time_s": wall_time_s,
        "agent_processes": agent_processes,
        "energy_balance_rel_error": max(a.balance_rel_error for a in arms.values()),
        "data_source": inputs.source, "data_dir": None if cfg.data is None else str(Path(cfg.data).resolve()),
        "scenario": scenario.name,
        "network": {"total_length_m": scenario.total_length_m, "pipes": len(scenario.pipes),
                    "dn_range": [min(p.kind.dn for p in scenario.pipes), max(p.kind.dn for p in scenario.pipes)],
                    "chp_max_kw": scenario.chp.max_thermal_kw},
        "constraints": {name: {k: a.meters[k] for k in ("steps", "steps_velocity_violation", "steps_head_violation",
                                                          "steps_chp_saturated", "max_velocity_ratio",
                                                          "max_pump_head_kpa")} for name, a in arms.items()},
        "arms": names,
        "peak_policy": peak_policy_of(cfg.controller, getattr(cfg, "peak_policy", None))
        if cfg.objective == "peak" else None,
        "band_c": [float(cfg.band_c[0]), float(cfg.band_c[1])],
        "fit_log": main.fit_log,
        "information": information_table(resolve_world(cfg), names, bound="bound" in more),
        **more,
        "daily": daily,
    }
