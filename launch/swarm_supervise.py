"""The launcher's watch over a running swarm: the plant, the aggregator and the router it started, each
restarted alone when it dies while the rest of the swarm goes on.

* a dead aggregator continues from its journal (`--resume`), the plant holding the clock meanwhile;
* a dead plant continues from its newest quarter-end checkpoint (`--resume`); the aggregator goes back to its
  journal's state at that step when the plant's readings come again (aggregator/node.py);
* a dead router (one the launcher started) is started again on the same endpoint with the same config; every
  node reconnects by itself.

Each at most SwarmOptions.*_restarts times; any other failure, or the --timeout, is a SwarmError.
"""
from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable

from dhn.launch.swarm_options import SwarmError, SwarmOptions
from dhn.launch.swarm_processes import ProcessSet, StopRequest

RESTARTED = ("aggregator", "plant", "router")
"""The nodes the launcher restarts, each counted in info["<name>_restarts"]."""


def _say(msg: str) -> None:
    print(f"dhn swarm: {msg}", file=sys.stderr, flush=True)


def _restart(ps: ProcessSet, procs: dict, name: str, argv: list[str], env_of: Callable[[str], dict],
             info: dict, limit: int, rc: int, how: str) -> None:
    info[f"{name}_restarts"] += 1
    _say(f"the {name} exited with code {rc}; restarting it {how} ({info[f'{name}_restarts']}/{limit})")
    procs[name] = ps.spawn(name, argv, append=True, env=env_of(name))


def supervise(ps: ProcessSet, opt: SwarmOptions, agg_argv: list[str], env_of: Callable[[str], dict], info: dict,
              stop: StopRequest, t_start: float) -> None:
    """Poll the processes until the plant and the aggregator finished, restarting a dead aggregator, plant or
    router (see the module docstring); SwarmError on any other failure or the --timeout."""
    procs: dict[str, subprocess.Popen] = {name: p for name, p, _ in ps.procs}
    for name in RESTARTED:
        info[f"{name}_restarts"] = 0
    plant_argv = list(procs["plant"].args)
    if "--resume" not in plant_argv:
        plant_argv.append("--resume")
    router_argv = list(procs["router"].args) if "router" in procs else None
    while True:
        stop.check()
        rc_plant, rc_agg = procs["plant"].poll(), procs["aggregator"].poll()
        if rc_agg not in (None, 0) and rc_plant is None and info["aggregator_restarts"] < opt.aggregator_restarts:
            # the aggregator died (crash, kill -9): a new one continues from its journal
            _restart(ps, procs, "aggregator", agg_argv + ["--resume"], env_of, info, opt.aggregator_restarts, rc_agg,
                     "from its journal")
            continue
        if rc_plant not in (None, 0) and rc_agg is None and info["plant_restarts"] < opt.plant_restarts:
            _restart(ps, procs, "plant", plant_argv, env_of, info, opt.plant_restarts, rc_plant,
                     "from its checkpoint")
            continue
        rc_router = procs["router"].poll() if router_argv is not None else None
        if rc_router is not None and info["router_restarts"] < opt.router_restarts:
            _restart(ps, procs, "router", router_argv, env_of, info, opt.router_restarts, rc_router,
                     "on the same endpoint")
            continue
        for name in ("router", "plant", "aggregator"):
            if name in procs:
                rc = procs[name].poll()
                if rc not in (None, 0):
                    raise SwarmError(f"the {name} node exited with code {rc}:\n{ps.log_tail(name)}")
        if rc_router == 0:
            raise SwarmError("the zenoh router stopped during the run")
        if rc_plant == 0 and rc_agg == 0:
            break
        if opt.timeout_s is not None and time.monotonic() - t_start > opt.timeout_s:
            raise SwarmError(f"the swarm run did not finish within {opt.timeout_s:.0f} s")
        time.sleep(0.05)
