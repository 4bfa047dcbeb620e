"""The `dhn` command line (also `python -m dhn`): simulate, swarm, monitor, report, policy fit, scenario."""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from dhn.bus.session import ZENOH_CONFIG_ENV, ConfigError, session_config
from dhn.engine.options import add_run_options, run_config
from dhn.errors import DhnError, fail
from dhn.launch.deploy import add_arguments as add_deploy_arguments
from dhn.launch.deploy import run as cmd_deploy
from dhn.launch.scenario_cli import add_scenario_parser, cmd_scenario
from dhn.launch.sweep_args import add_sweep_parser
from dhn.monitor.live import cmd_monitor as cmd_terminal_monitor
from dhn.monitor.web.cli import add_web_arguments

# The other subcommands' modules are imported in main()'s dispatch, when that subcommand runs (startup time).


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="dhn", description="Model-free control of TCLs on a district-heating network")
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_run_options(sub.add_parser("simulate", help="in-process, deterministic simulation"))
    sw = sub.add_parser("swarm", help="distributed over zenoh: router, plant, aggregator, one process per agent")
    add_run_options(sw, out_required=False)
    sw.add_argument("--agents-per-process", type=int, default=1)
    g = sw.add_mutually_exclusive_group()
    g.add_argument("--router", default=None, help="join the zenoh router at ENDPOINT")
    g.add_argument("--listen", default="tcp/127.0.0.1:7447", help="start a router listening here")
    sw.add_argument("--realtime", type=float, default=0.0,
                    help="simulated seconds per wall second (0: as fast as possible)")
    sw.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                    help="continue the swarm run recorded in RUN_DIR (its options come from RUN_DIR/run.json)")
    sw.add_argument("--prefix", default="dhn", help="key-expression prefix")
    sw.add_argument("--apply", choices=("award", "agent"), default="award",
                    help="plant steps on the clearing's award (default) or waits for every agent's valve command")
    sw.add_argument("--valve-timing", choices=("deferred", "prompt"), default="deferred",
                    help="agents publish valve k from the priority relayed in readings k+1 (one wake-up per step) or "
                         "at once on the clearing (--apply agent implies prompt)")
    sw.add_argument("--concentrators", type=int, default=0,
                    help="concentrator nodes between the agents and the aggregator (hierarchical clearing)")
    sw.add_argument("--valve-confirm", choices=("every", "change"), default="every",
                    help="agents confirm every market valve each step, or only when it moves (the plant steps on "
                         "the award either way; fewer messages)")
    sw.add_argument("--spawn", choices=("fork", "exec"), default="fork",
                    help="agent processes forked from one supervisor (fast start) or one interpreter each")
    sw.add_argument("--bid-timeout", type=float, default=5.0,
                    help="aggregator's longest wait for a live agent's bid, s")
    sw.add_argument("--agent-timeout", type=float, default=5.0, help="plant's longest wait for a valve command, s")
    sw.add_argument("--start-timeout", type=float, default=300.0, help="longest wait for every agent to join, s")
    sw.add_argument("--timeout", type=float, default=None, help="give up after this many wall seconds")
    sw.add_argument("--keep-logs", action="store_true", help="keep the processes' log folder")
    sw.add_argument("--no-auth", action="store_true",
                    help="a local router without authentication and access control (default: per-run credentials)")
    sw.add_argument("--zenoh-config", action="append", default=None, metavar="[ROLE=]FILE",
                    help="with --router: zenoh config (credentials, TLS) of every process, or of ROLE (plant, "
                         "aggregator, agents; '{j}' in an agents FILE: the process index); "
                         "repeatable (docs/SECURITY.md)")
    mo = sub.add_parser("monitor", help="attach to a running swarm")
    mo.add_argument("--connect", default=None, help="the swarm's router (required unless --run)")
    mo.add_argument("--once", action="store_true")
    mo.add_argument("--json", action="store_true")
    mo.add_argument("--prefix", default="dhn")
    mo.add_argument("--timeout", type=float, default=10.0)
    mo.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                    help="zenoh config with the monitor's credentials (default $DHN_ZENOH_CONFIG; docs/SECURITY.md)")
    add_web_arguments(mo)      # --web [HOST:]PORT, --run RUN_DIR, ... (dhn/monitor/web/cli.py)
    rp = sub.add_parser("report", help="render PNG figures of a run folder")
    rp.add_argument("run_dir", type=Path)
    rp.add_argument("--data", type=Path, default=None, metavar="DIR",
                    help="the run's data folder, for the forecast-error table of a run with non-perfect forecasts "
                         "(default: the one summary.json records; older runs record none)")
    po = sub.add_parser("policy", help="fitted Q-iteration policy tools")
    posub = po.add_subparsers(dest="policy_cmd", required=True)
    pf = posub.add_parser("fit", help="fit the FQI policy from a tuples file")
    pf.add_argument("--tuples", type=Path, required=True)
    pf.add_argument("--out", type=Path, required=True)
    pf.add_argument("--strategy", choices=("backward", "full"), default="backward")
    pf.add_argument("--seed", type=int, default=0)
    add_sweep_parser(sub)
    add_scenario_parser(sub)
    add_deploy_arguments(sub.add_parser("deploy", help="credentials and router config of a docker-compose deployment"))
    return ap


def cmd_simulate(a) -> int:
    from dhn.engine.simulate import simulate  # startup time: loaded when the subcommand runs
    s = simulate(run_config(a))
    print(json.dumps({"out": str(a.out), "days": s["days"], "wall_time_s": round(s["wall_time_s"], 2),
                      "energy_balance_rel_error": s["energy_balance_rel_error"]}))
    return 0


def cmd_monitor(a) -> int:
    """`dhn monitor`: the terminal view of a live swarm, or (--web, --run) the web dashboard."""
    if a.zenoh_config is not None:   # dhn.bus.session.open_session reads it
        try:
            session_config(config_file=a.zenoh_config)
        except ConfigError as e:
            return fail(f"--zenoh-config: {e}")
        os.environ[ZENOH_CONFIG_ENV] = str(a.zenoh_config)
    if getattr(a, "web", None) is not None or getattr(a, "run", None) is not None:
        from dhn.monitor.web.server import cmd_web  # startup time: the terminal monitor needs no web dashboard
        return cmd_web(a)
    return cmd_terminal_monitor(a)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if a.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        if a.cmd == "simulate":
            return cmd_simulate(a)
        if a.cmd == "sweep":
            from dhn.launch.sweep import cmd_sweep  # startup time: the engine and Ray load only for a sweep
            return cmd_sweep(a)
        if a.cmd == "policy":
            from dhn.launch.policy_cli import cmd_policy_fit  # startup time: loaded when the subcommand runs
            return cmd_policy_fit(a)
        if a.cmd == "report":
            from dhn.report.report import cmd_report  # startup time: loaded when the subcommand runs
            return cmd_report(a)
        if a.cmd == "swarm":
            from dhn.launch.swarm import cmd_swarm  # startup time: loaded when the subcommand runs
            return cmd_swarm(a)
        if a.cmd == "monitor":
            return cmd_monitor(a)
        if a.cmd == "scenario":
            return cmd_scenario(a)
        if a.cmd == "deploy":
            return cmd_deploy(a)
    except DhnError as e:
        return fail(str(e), e.exit_code)
    except KeyboardInterrupt:
        return 130
    return 1


if __name__ == "__main__":
    sys.exit(main())
