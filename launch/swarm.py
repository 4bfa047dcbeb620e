"""`dhn swarm`: the run of `dhn simulate`, distributed over zenoh.

The launcher starts (or joins) a zenoh router, the plant node (plant_sim/node.py), the aggregator
node (aggregator/node.py) and the agent processes (agents/node.py: one OS process per agent, or K
agents per process), waits for the run on the simulated clock to finish, collects the plant's and
the aggregator's records and writes the same run folder as `dhn simulate` (dhn/engine/summary.py)
with "mode": "swarm". Every process it started is stopped on the way out, also on errors and
Ctrl-C (and each child has PR_SET_PDEATHSIG, so none survives a killed launcher). A plant, aggregator or
router that dies meanwhile is restarted alone, the rest of the swarm staying up (swarm_supervise.py).

For `--controller fqi` the yardstick arms (default, mpc) are simulated in-process with
engine.inprocess.run_arm, as `dhn simulate` does; the fqi arm runs distributed.

The parts: swarm_options.py (SwarmOptions, SwarmError), swarm_processes.py (the process set),
swarm_zenoh.py (each process's zenoh config), swarm_records.py (run.json, journal, checkpoints, resume),
swarm_supervise.py (the watch over the running nodes).
"""
from __future__ import annotations

import json
import logging
import math
import shutil
import signal
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dhn.aggregator.choices import FQI_CONTROLLERS
from dhn.aggregator.controllers import QUARTERS_PER_DAY
from dhn.aggregator.costs import thermal_price_eur_mwh
from dhn.aggregator.plugins import check_resumable, uses_market
from dhn.bus.security import agent_ids, format_ids
from dhn.bus.session import ZENOH_CONFIG_ENV, wait_listening
from dhn.engine.config import InputError, RunConfig, compared
from dhn.engine.inprocess import ArmResult
from dhn.engine.options import run_config
from dhn.engine.simulate import arm_names, make_controller, make_plant, prepare, run_summary, simulate_arm
from dhn.engine.summary import daily_rows, write_run
from dhn.engine.yardsticks import run_yardsticks
from dhn.launch.swarm_options import SwarmError, SwarmOptions, swarm_options
from dhn.launch.swarm_processes import ProcessSet, StopRequest, child_env, port_in_use
from dhn.launch.swarm_records import (
    RUN_FILE,
    check_resume_records,
    journal_path,
    journal_summary,
    load_run_file,
    plant_checkpoint_path,
    read_results,
    save_run,
)
from dhn.launch.swarm_supervise import supervise
from dhn.launch.swarm_zenoh import (
    ZENOH_ROLES,
    ZenohConfigs,
    concentrator_groups,
    generated_zenoh_configs,
    parse_zenoh_config_options,
    user_zenoh_configs,
)
from dhn.plant_sim.checkpoint import latest_step
from dhn.progress import Progress

__all__ = [  # the names callers import from here (the parts live in the swarm_* modules)
    "RUN_FILE", "ZENOH_ROLES", "DistributedRun", "ProcessSet", "SwarmError", "SwarmOptions", "ZenohConfigs",
    "check_resume_records", "child_env", "cmd_swarm", "concentrator_groups", "generated_zenoh_configs",
    "journal_path", "journal_summary", "load_run_file", "parse_zenoh_config_options", "plant_checkpoint_path",
    "read_results", "run_distributed", "save_run", "swarm", "user_zenoh_configs",
]

log = logging.getLogger("dhn.swarm")


@dataclass
class DistributedRun:
    """What the distributed arm left: the plant's and the aggregator's `--result` records, and how it ran."""
    plant: dict
    aggregator: dict
    info: dict


def _run_args(cfg) -> list[str]:
    a = ["--controller", cfg.controller, "--objective", cfg.objective, "--days", str(cfg.days),
         "--start", cfg.start.isoformat(), "--seed", str(cfg.seed), "--plant-dt", repr(float(cfg.plant_dt_s)),
         "--dispatch-dt", repr(float(cfg.dispatch_dt_s))]
    if cfg.buildings is not None:
        a += ["--buildings", str(cfg.buildings)]
    if cfg.data is not None:
        a += ["--data", str(Path(cfg.data).resolve())]
    if cfg.scenario is not None:
        a += ["--scenario", str(Path(cfg.scenario).resolve())]
    if cfg.objective == "peak" and getattr(cfg, "peak_policy", None):
        a += ["--peak-policy", cfg.peak_policy]
    if getattr(cfg, "heating", None):
        a += ["--heating", cfg.heating]
    band = getattr(cfg, "band_c", None)
    if band is not None and tuple(band) != (19.5, 20.5):
        a += ["--band", f"{float(band[0])!r},{float(band[1])!r}"]
    # the world and its pieces as given: every node resolves them alike (dhn.plant_sim.world.resolve_information)
    for option, value in (("--world", getattr(cfg, "world", "ideal")), ("--forecast", getattr(cfg, "forecast", None)),
                          ("--sensor-noise", getattr(cfg, "sensor_noise_k", None)),
                          ("--gains", getattr(cfg, "gains", None)), ("--stock", getattr(cfg, "stock", None))):
        if value is not None and not (option == "--world" and value == "ideal"):
            a += [option, repr(float(value)) if option == "--sensor-noise" else str(value)]
    return a


@dataclass
class _Launch:
    """What every process of one swarm run is started with."""
    cfg: RunConfig
    opt: SwarmOptions
    ps: ProcessSet
    zc: ZenohConfigs
    endpoint: str
    run_id: str
    workdir: Path
    n_buildings: int
    py: str = sys.executable

    @property
    def verbose(self) -> list[str]:
        return ["-v"] if self.opt.verbose else []


def _start_router(lc: _Launch) -> None:
    """A local zenoh router on --listen (SwarmError if the port is taken or it does not come up)."""
    opt, endpoint, zc = lc.opt, lc.endpoint, lc.zc
    if port_in_use(endpoint):
        raise SwarmError(f"--listen: {endpoint} is already in use (another router? join it with --router)")
    lc.ps.spawn("router", [lc.py, "-m", "dhn.launch.router", "--listen", endpoint, "--run-id", lc.run_id]
                + (["--config", zc.router] if zc.router else []))
    if not wait_listening(endpoint, 20.0):
        raise SwarmError(f"the zenoh router did not come up on {endpoint}:\n{lc.ps.log_tail('router')}")
    if zc.monitor:
        log.info("swarm: authentication and access control on; watch with: dhn monitor --connect %s "
                 "--prefix %s --zenoh-config %s", endpoint, opt.prefix, zc.monitor)


def _start_nodes(lc: _Launch, resume: bool, info: dict) -> list[str]:
    """The plant, the concentrators and the aggregator; returns the aggregator's argv (for a restart)."""
    cfg, opt, ps, zc, py, v, workdir = lc.cfg, lc.opt, lc.ps, lc.zc, lc.py, lc.verbose, lc.workdir
    common = ["--connect", lc.endpoint, "--prefix", opt.prefix, "--run-id", lc.run_id] + _run_args(cfg)
    ps.spawn("plant", [py, "-m", "dhn.plant_sim.node", *common, "--realtime", repr(float(opt.realtime)),
                       "--apply", opt.apply, "--agent-timeout", repr(opt.agent_timeout_s),
                       "--start-timeout", repr(opt.start_timeout_s), "--result", str(workdir / "plant.npz"),
                       "--aggregator-grace", repr(float(opt.aggregator_grace_s)),
                       "--checkpoint", str(plant_checkpoint_path(cfg.out))] + (["--resume"] if resume else [])
             + ([] if uses_market(cfg.controller) else ["--no-market"])
             + (["--concentrators", str(opt.concentrators)] if opt.concentrators and opt.apply == "award" else [])
             + (["--progress"] if cfg.progress else []) + v, env=zc.env("plant"))
    agg_argv = [py, "-m", "dhn.aggregator.node", *common, "--bid-timeout", repr(opt.bid_timeout_s),
                "--result", str(workdir / "aggregator.npz"), "--journal", str(journal_path(cfg.out))] + v \
        + (["--concentrators", str(opt.concentrators)] if opt.concentrators else [])
    for name, ids in concentrator_groups(lc.n_buildings, opt):
        ps.spawn(f"concentrator-{name}", [py, "-m", "dhn.aggregator.concentrator_node", "--connect", lc.endpoint,
                                           "--prefix", opt.prefix, "--name", name, "--buildings", format_ids(ids),
                                           "--bid-timeout", repr(opt.bid_timeout_s), "--run-id", lc.run_id] + v,
                 env=zc.env(f"concentrator-{name}"))
    if resume:   # both continue from the plant's newest quarter-end state; later records are replayed
        step = latest_step(plant_checkpoint_path(cfg.out))
        info["resumed_at_step"] = step
        ps.spawn("aggregator", agg_argv + ["--resume", "--resume-at", str(-1 if step is None else step)],
                 env=zc.env("aggregator"))
    else:
        ps.spawn("aggregator", agg_argv, env=zc.env("aggregator"))
    return agg_argv


def _start_agents(lc: _Launch, n_proc: int, info: dict) -> None:
    """The agent processes: one supervisor forking n_proc of them, or n_proc interpreters."""
    opt, ps, zc, py, n_buildings, k = lc.opt, lc.ps, lc.zc, lc.py, lc.n_buildings, lc.opt.agents_per_process
    timing = "prompt" if opt.apply == "agent" else opt.valve_timing   # the plant waits for the commands
    info["valve_timing"] = timing
    confirm = opt.valve_confirm if timing == "deferred" else "every"
    info["valve_confirm"] = confirm
    agent_args = ["--connect", lc.endpoint, "--prefix", opt.prefix, "--run-id", lc.run_id,
                  "--join-timeout", repr(opt.start_timeout_s), "--valve-timing", timing,
                  "--valve-confirm", confirm] + lc.verbose
    # with credentials each agent process asks for its own ids (process j: j*k ..), the ones its user covers
    ids = agent_ids(n_buildings, k)
    if opt.spawn == "fork":
        ps.spawn("agents", [py, "-m", "dhn.agents.node", *agent_args, "--count", str(k), "--processes", str(n_proc),
                            "--total", str(n_buildings)]
                 + (["--want", f"0-{n_buildings - 1}"] if zc.want else [])
                 + (["--zenoh-config", zc.agents_pattern] if zc.agents_pattern else []))
    else:
        for j in range(n_proc):
            ps.spawn(f"agents-{j}", [py, "-m", "dhn.agents.node", *agent_args, "--count", str(len(ids[j]))]
                     + (["--want", format_ids(ids[j])] if zc.want else [])
                     + (["--zenoh-config", zc.agents[j]] if zc.agents[j] else []))


def run_distributed(cfg, opt: SwarmOptions, n_buildings: int, resume: bool = False) -> DistributedRun:
    """Run the swarm arm (or continue it from its folder's records): the plant's and the aggregator's records
    and the run's info."""
    k = opt.agents_per_process
    n_proc = math.ceil(n_buildings / k)
    zc = user_zenoh_configs(opt, n_proc)          # InputError before anything starts
    workdir = Path(tempfile.mkdtemp(prefix="dhn-swarm-"))
    run_id = f"dhn-swarm-{uuid.uuid4().hex[:12]}"
    endpoint = opt.router or opt.listen
    env = child_env()
    if opt.router is None:
        env.pop(ZENOH_CONFIG_ENV, None)          # a local swarm: the launcher's own configs or none
        if opt.auth:
            zc = generated_zenoh_configs(opt, workdir, n_buildings)
    ps = ProcessSet(run_id, workdir, env)
    lc = _Launch(cfg, opt, ps, zc, endpoint, run_id, workdir, n_buildings)
    info = {"run_id": run_id, "endpoint": endpoint, "router_started": opt.router is None, "agent_processes": n_proc,
            "agents_per_process": k, "spawn": opt.spawn, "apply": opt.apply, "logs": str(workdir), "auth": zc.mode}
    ok = False
    t_start = time.monotonic()
    # Ctrl-C and SIGTERM only set a flag that the supervision loop turns into KeyboardInterrupt between two
    # polls: raised asynchronously, it can land inside Popen.poll() while that holds the Popen's wait lock,
    # and the final wait of stop_all() then blocks on that lock for ever
    stop = StopRequest()
    old_handlers = {sig: signal.signal(sig, stop.set) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        if opt.router is None:
            _start_router(lc)
        agg_argv = _start_nodes(lc, resume, info)
        _start_agents(lc, n_proc, info)
        supervise(ps, opt, agg_argv, lambda name: {} if name == "router" else zc.env(name), info, stop, t_start)
        info["run_wall_s"] = time.monotonic() - t_start
        plant_rec, agg_rec = read_results(workdir)
        agent_rcs = [p.poll() for name, p, _ in ps.procs if name.startswith("agents")]
        ok = True
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        ps.stop_all()
        if zc.directory is not None and not opt.keep_logs:   # this run's passwords: useless now, never left behind
            shutil.rmtree(zc.directory, ignore_errors=True)
        if ok and not opt.keep_logs:
            shutil.rmtree(workdir, ignore_errors=True)
            info["logs"] = None
    info["agents_exit_codes"] = sorted({rc for rc in agent_rcs if rc is not None})
    return DistributedRun(plant_rec, agg_rec, info)


def _distributed_arm(name: str, run: DistributedRun) -> ArmResult:
    """The swarm arm's ArmResult from the plant's and the aggregator's records."""
    plant_rec, agg_rec = run.plant, run.aggregator
    s = plant_rec["series"]
    return ArmResult(
        name=name, chp_kw=s["chp_kw"], setpoint_kw=s["setpoint_kw"], mean_air_c=s["mean_air_c"],
        min_air_c=s["min_air_c"], max_air_c=s["max_air_c"], air_c=plant_rec["air_c"], violation_kh=s["violation_kh"],
        pipe_loss_kwh=s["pipe_loss_kwh"], heat_kwh=s["heat_kwh"], priority=s["priority"],
        balance_rel_error=plant_rec["balance_rel_error"], meters=plant_rec["meters"], sim_steps=plant_rec["sim_steps"],
        wall_time_s=plant_rec["wall_time_s"], tuples=agg_rec["tuples"], fit_log=agg_rec["fit_log"],
        day_states=agg_rec["day_states"])


def _swarm_info(cfg, run: DistributedRun) -> dict:
    """summary.json's "swarm": how the run went (processes, journal, node statistics, cycle and phase times)."""
    plant_rec, agg_rec = run.plant, run.aggregator
    cyc = np.asarray(plant_rec["cycle_s"]) * 1000.0
    swarm_info = dict(run.info)
    swarm_info["journal"] = journal_summary(journal_path(cfg.out))
    swarm_info.update({
        "startup_s": plant_rec["startup_s"], "all_agents_joined": plant_rec["all_joined"],
        "plant": plant_rec["stats"], "aggregator": agg_rec["stats"],
        "malformed": {"plant": plant_rec["malformed"], "aggregator": agg_rec["malformed"]},
        "cycle_ms": {"median": float(np.median(cyc)) if cyc.size else None,
                     "p99": float(np.percentile(cyc, 99)) if cyc.size else None,
                     "max": float(cyc.max()) if cyc.size else None, "n": int(cyc.size)},
        "phase_ms": {name: {"median": float(np.median(v)) * 1000.0, "p99": float(np.percentile(v, 99)) * 1000.0}
                     for name, v in (("plant_step", np.asarray(plant_rec.get("step_s", []))),
                                     ("readings_to_valves", np.asarray(plant_rec.get("wait_s", []))),
                                     ("clearing_to_plant_main", np.asarray(plant_rec.get("wake_s", []))))
                     if v.size},
        "simulated_days_per_wall_hour": cfg.days * 3600.0 / plant_rec["wall_time_s"] if plant_rec["wall_time_s"] > 0
        else None,
    })
    return swarm_info


def _check_options(cfg, opt: SwarmOptions, n_buildings: int, resume: bool) -> None:
    """InputError naming the option unless the swarm options fit the run (and its folder)."""
    if opt.concentrators > math.ceil(n_buildings / opt.agents_per_process):
        raise InputError(f"--concentrators: {opt.concentrators} is more than the "
                         f"{math.ceil(n_buildings / opt.agents_per_process)} agent processes")
    if not resume and journal_path(cfg.out).exists():
        raise InputError(f"--out: {journal_path(cfg.out)} holds the journal of an earlier run "
                         "(choose another --out, or delete it)")


def swarm(cfg, opt: SwarmOptions, resume: bool = False) -> dict:
    """`dhn swarm`: run, write the run folder, return the summary (the same keys as engine.simulate.simulate)."""
    t0 = time.monotonic()
    if opt.agents_per_process < 1:
        raise InputError("--agents-per-process: must be >= 1")
    if opt.concentrators < 0:
        raise InputError("--concentrators: must be >= 0")
    if opt.realtime < 0:
        raise InputError("--realtime: must be >= 0")
    inputs, scenario, start_row = prepare(cfg)
    _check_options(cfg, opt, scenario.n_buildings, resume)
    names = arm_names(cfg)
    nq = cfg.days * QUARTERS_PER_DAY
    if resume:
        check_resumable(cfg.controller)     # ControllerResumeError before any process starts
        check_resume_records(cfg.out)
    if not resume:
        save_run(cfg, opt)
        for stale in plant_checkpoint_path(cfg.out).parent.glob("plant.sqlite*"):
            stale.unlink()     # states of a run whose journal is gone: nothing could continue them
    run = run_distributed(cfg, opt, scenario.n_buildings, resume)
    main_name = names[-1]
    ctl_name = make_controller(cfg.controller, cfg.objective, scenario, cfg.seed, inputs=inputs, start_row=start_row,
                               band_c=cfg.band_c).name
    arms = {}
    yard = [n for n in names if n != main_name]
    ctls = {}
    if yard:
        bar = Progress(nq * len(yard), f"yardsticks {'+'.join(yard)} (in-process)", enabled=cfg.progress)
        for i, name in enumerate(yard):
            arms[name], ctls[name] = simulate_arm(name, cfg, scenario, inputs, start_row, bar, i * nq)
        bar.close()
    arms[main_name] = _distributed_arm(ctl_name, run)
    arms = {n: arms[n] for n in names}
    main = arms[main_name]
    sl = slice(start_row, start_row + nq)
    lam = thermal_price_eur_mwh(inputs.price_eur_mwh[sl], scenario.chp.gas_eur_mwh, scenario.chp.eta, scenario.chp.phi)
    daily = daily_rows(main, cfg.start, cfg.days, lam, np.asarray(inputs.outdoor_c[sl]),
                       baseline=arms["default"] if compared(cfg.controller) else None,
                       mpc=arms.get("mpc"), p_max_kw=scenario.chp.max_thermal_kw, band_c=cfg.band_c)
    more = run_yardsticks(cfg, scenario, inputs, start_row, arms, ctls, daily, lam, make_plant)
    summary = run_summary(cfg, "swarm", scenario, inputs, names, arms, daily, time.monotonic() - t0,
                          agent_processes=run.info["agent_processes"], swarm=_swarm_info(cfg, run), **more)
    extra = {"price_eur_mwh": np.asarray(inputs.price_eur_mwh[sl]), "lambda_eur_mwh": lam,
             "outdoor_c": np.asarray(inputs.outdoor_c[sl])}
    write_run(cfg.out, summary, arms, main.tuples if cfg.controller in FQI_CONTROLLERS else None, extra)
    return summary


def cmd_swarm(a) -> int:
    """`dhn swarm` (or `dhn swarm --resume RUN_DIR`): InputError (exit 2) or SwarmError (exit 1) on failure."""
    if a.resume is not None:
        cfg, opt = load_run_file(a.resume, progress=not a.quiet)
        return _print_result(a.resume, swarm(cfg, opt, resume=True))
    if a.out is None:
        raise InputError("--out: required (or --resume RUN_DIR)")
    cfg = run_config(a)
    opt = swarm_options(a, parse_zenoh_config_options(getattr(a, "zenoh_config", None)))
    return _print_result(a.out, swarm(cfg, opt))


def _print_result(out: Path, s: dict) -> int:
    sw = s["swarm"]
    print(json.dumps({"out": str(out), "days": s["days"], "wall_time_s": round(s["wall_time_s"], 2),
                      "agent_processes": s["agent_processes"], "startup_s": round(sw["startup_s"], 2),
                      "cycle_ms_median": sw["cycle_ms"]["median"], "cycle_ms_p99": sw["cycle_ms"]["p99"],
                      "energy_balance_rel_error": s["energy_balance_rel_error"]}))
    return 0
