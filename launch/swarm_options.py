"""The options of one `dhn swarm` run (`SwarmOptions`) and the error of a swarm that could not complete."""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from dhn.errors import DhnError


class SwarmError(DhnError, RuntimeError):
    """A swarm process failed or the run could not complete."""

    exit_code = 1


@dataclass
class SwarmOptions:
    agents_per_process: int = 1
    router: str | None = None             # join this router instead of starting one
    listen: str = "tcp/127.0.0.1:7447"
    realtime: float = 0.0
    prefix: str = "dhn"
    apply: str = "award"
    valve_timing: str = "deferred"          # agents: valve k from the relayed priority (deferred) or the clearing
    valve_confirm: str = "every"            # agents: confirm each market valve every step, or on "change" only
    spawn: str = "fork"                   # fork: one supervisor forks the agent processes; exec: one exec each
    bid_timeout_s: float = 5.0
    agent_timeout_s: float = 5.0
    start_timeout_s: float = 300.0
    timeout_s: float | None = None        # whole run, wall seconds
    aggregator_restarts: int = 5          # a dead aggregator is restarted from its journal this often
    aggregator_grace_s: float = 120.0     # the plant holds the clock this long for it
    plant_restarts: int = 5               # a dead plant is restarted from its checkpoint this often
    router_restarts: int = 5              # a dead router (started by the launcher) is restarted this often
    concentrators: int = 0                # > 0: this many concentrator nodes between the agents and the aggregator
    keep_logs: bool = False
    verbose: bool = False
    auth: bool = True                     # a local router: per-run credentials and access control (--no-auth: none)
    zenoh_config: dict[str, str] = field(default_factory=dict)   # with --router: role ("" = every role) -> file


def swarm_options(a: argparse.Namespace, zenoh_config: dict[str, str]) -> SwarmOptions:
    """The SwarmOptions of `dhn swarm`'s parsed command line (`zenoh_config`: its parsed --zenoh-config)."""
    return SwarmOptions(agents_per_process=a.agents_per_process, router=a.router, listen=a.listen,
                        realtime=a.realtime, prefix=a.prefix, apply=getattr(a, "apply", "award"),
                        valve_timing=getattr(a, "valve_timing", "deferred"),
                        valve_confirm=getattr(a, "valve_confirm", "every"),
                        concentrators=getattr(a, "concentrators", 0),
                        spawn=getattr(a, "spawn", "fork"), bid_timeout_s=getattr(a, "bid_timeout", 5.0),
                        agent_timeout_s=getattr(a, "agent_timeout", 5.0),
                        start_timeout_s=getattr(a, "start_timeout", 300.0), timeout_s=getattr(a, "timeout", None),
                        keep_logs=getattr(a, "keep_logs", False), verbose=getattr(a, "verbose", False),
                        auth=not getattr(a, "no_auth", False), zenoh_config=zenoh_config)
