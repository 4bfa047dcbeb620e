"""The in-process runner: one plant, its agents and the aggregator in one Python process.

The agents' and the aggregator's pure logic (agents/, aggregator/) runs here exactly as in the
swarm's nodes; the runner only moves the values between them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dhn.agents.pool import AgentPool
from dhn.aggregator.controllers import QUARTERS_PER_DAY
from dhn.aggregator.logic import AggregatorLogic
from dhn.progress import Progress
from dhn.plant_sim.plant import Plant
from dhn.plant_sim.recorder import QuarterRecorder


@dataclass
class ArmResult:
    """Quarter-hour series and meters of one controller over the whole run."""

    name: str
    chp_kw: np.ndarray
    setpoint_kw: np.ndarray
    mean_air_c: np.ndarray
    min_air_c: np.ndarray
    max_air_c: np.ndarray
    air_c: np.ndarray            # (quarters, buildings) float32, at the end of each quarter
    violation_kh: np.ndarray     # (quarters,) comfort Kelvin-hours summed over buildings
    pipe_loss_kwh: np.ndarray
    heat_kwh: np.ndarray
    priority: np.ndarray
    balance_rel_error: float
    meters: dict
    sim_steps: int
    wall_time_s: float
    tuples: dict | None = None
    fit_log: list = field(default_factory=list)
    day_states: list = field(default_factory=list)


def run_arm(plant: Plant, controller, days: int, dispatch_dt_s: float = 60.0,
            progress: Progress | None = None, progress_offset: int = 0) -> ArmResult:
    """Simulate `days` days of the plant under `controller` (see aggregator.controllers).

    Per dispatch interval: the plant's readings go to the agents (bids, or their thermostats when
    the controller runs no market), the bids to the aggregator (PI + clearing), the cleared
    priority back to the agents (valves), the valves to the plant, which steps.
    """
    t0 = time.monotonic()
    sc = plant.scenario
    plant_per_dispatch = int(round(dispatch_dt_s / plant.dt_s))
    if plant_per_dispatch < 1 or abs(plant_per_dispatch * plant.dt_s - dispatch_dt_s) > 1e-9:
        raise ValueError("dispatch_dt_s must be a multiple of the plant step")
    steps_per_q = int(round(900.0 / plant.dt_s))
    agg = AggregatorLogic(controller, plant.inputs, plant.start_row, sc.chp, dispatch_dt_s,
                          max_flow_kg_s=max_flow_target_kg_s(plant))
    agents = AgentPool(plant.b.design_heat_kw, sc.chp.supply_temp_c, plant.air_c)
    rec = QuarterRecorder(days, plant.b.n)
    for d in range(days):
        agg.begin_day(d, plant.air_c)
        for q in range(QUARTERS_PER_DAY):
            sp = agg.begin_quarter(q, plant.readings())
            for s in range(steps_per_q):
                if s % plant_per_dispatch == 0:
                    r = plant.readings()
                    if agg.uses_market:
                        corner, flow = agents.bids(r)
                        valves = agents.valves(agg.dispatch(r, corner, flow))
                    else:
                        valves = agents.thermostat(r)
                plant.step(valves)
                rec.after_step(plant)
            p_mean = rec.end_quarter(plant, sp, agg.priority if agg.uses_market else None)
            agg.end_quarter(q, p_mean, plant.readings())
            if progress is not None:
                progress.update(progress_offset + d * QUARTERS_PER_DAY + q + 1)
        agg.end_day(rec.day_peak_kw(d), plant.air_c)
    tuples = controller.tuples.arrays() if hasattr(controller, "tuples") else None
    return ArmResult(
        name=controller.name, air_c=rec.air_c, balance_rel_error=plant.energy_balance_rel_error(),
        meters=dict(plant.meters.__dict__), sim_steps=plant.step_index, wall_time_s=time.monotonic() - t0,
        tuples=tuples, fit_log=list(getattr(controller, "fit_log", [])), day_states=agg.day_states, **rec.series)


def max_flow_target_kg_s(plant: Plant) -> float:
    """Upper clamp of the PI's flow target: twice every substation's largest flow."""
    from dhn.substation import SUBSTATION_MAX_FLOW_KG_S
    return 2.0 * SUBSTATION_MAX_FLOW_KG_S * plant.b.n
