"""zenoh sessions of the swarm's nodes: config, opening (with retry), endpoints, shutting down.

Light (zenoh, imported when a session is made, and the standard library), so the agent processes
can import it. docs/PROTOCOL.md, "Transport", describes how the nodes connect.
"""
from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from collections.abc import Callable

from dhn.errors import DhnError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# One tokio worker thread per process for every zenoh runtime: a message is then received, handed
# to the Python callback and the reply written without hopping between threads. On a 2-core machine
# with 100 client processes this cuts the CPU per delivered message about four-fold.
# An explicit ZENOH_RUNTIME in the environment wins.
SINGLE_THREAD_RUNTIME = ("(rx: (handover: app), tx: (handover: app), net: (handover: app), "
                         "acc: (handover: app), app: (worker_threads: 1, max_blocking_threads: 2))")

ZENOH_CONFIG_ENV = "DHN_ZENOH_CONFIG"
"""Environment variable naming a node's zenoh config file (credentials, TLS; docs/SECURITY.md)."""

log = logging.getLogger("dhn.bus")


def env_default(name: str, default=None, cast=str):
    """Default of a node option from the environment variable DHN_<NAME> (docker-compose configuration)."""
    v = os.environ.get(f"DHN_{name}")
    if v is None or v == "":
        return default
    return cast(v)


class ConfigError(DhnError, ValueError):
    """A zenoh config file that cannot be read or is not a valid zenoh config."""


class NodeOptionError(DhnError, ValueError):
    """A node process's command-line option that cannot work; the message names it. The process's main prints
    `WHO: error: <message>` (`report_node_error`) and exits with its exit_code."""


def report_node_error(who: str, e: DhnError) -> int:
    """Print a node process's DhnError as one line `WHO: error: <message>` on stderr; return its exit code."""
    print(f"{who}: error: {e}", file=sys.stderr)
    return e.exit_code


def zenoh_error_text(e: BaseException) -> str:
    """zenoh's error message on one line, without the Rust source location."""
    text = " ".join(str(e).split())
    cut = text.find(" at /")
    return text[:cut] if cut > 0 else text


def session_config(mode: str = "client", connect: str | list[str] | None = None,
                   listen: str | list[str] | None = None, config_file: str | os.PathLike | None = None):
    """A zenoh Config: `mode` "client" (connect to a router) or "router" (listen), multicast scouting off.

    `config_file` (.json5/.json/.yaml): a zenoh config to start from (credentials, TLS, access control);
    `mode`, the endpoints given here and the scouting setting override it. ConfigError if it is unusable."""
    import zenoh
    if config_file is not None:
        path = os.fspath(config_file)
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: no such zenoh config file")
        try:
            c = zenoh.Config.from_file(path)
        except Exception as e:
            raise ConfigError(f"{path}: not a valid zenoh config: {zenoh_error_text(e)}") from None
    else:
        c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect] if isinstance(connect, str) else list(connect)))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([listen] if isinstance(listen, str) else list(listen)))
    c.insert_json5("scouting/multicast/enabled", "false")
    if mode == "client":   # back on a restarted router within 1 s (zenoh's default backoff: 1, 2, 4, 4 s)
        c.insert_json5("connect/retry", '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0}')
    if mode == "router":   # a router stalls ~10 s closing a silently dead link (zenoh's SO_LINGER): keep the
        c.insert_json5("transport/link/tx/lease", "30000")   # healthy sessions through it (tests/launch/test_faults.py)
    return c


def prepare_runtime() -> None:
    """Pick the zenoh runtime threading before the first session opens (see SINGLE_THREAD_RUNTIME)."""
    os.environ.setdefault("ZENOH_RUNTIME", SINGLE_THREAD_RUNTIME)


def open_session(connect: str, mode: str = "client", timeout_s: float = 30.0, listen: str | None = None,
                 config_file: str | os.PathLike | None = None):
    """Open a zenoh session in client mode on the router at `connect`, retrying until `timeout_s`.

    `config_file`: a zenoh config file (session_config); None: $DHN_ZENOH_CONFIG if set, else none (no
    credentials). ConfigError (at once) if the file is unusable; ConnectionError after `timeout_s` if the
    router cannot be reached or refuses the session (wrong credentials, untrusted certificate)."""
    prepare_runtime()
    import zenoh
    if config_file is None:
        config_file = os.environ.get(ZENOH_CONFIG_ENV) or None
    session_config(mode, connect=connect, listen=listen, config_file=config_file)   # ConfigError now, not later
    deadline = time.monotonic() + timeout_s
    delay = 0.05
    while True:
        try:
            return zenoh.open(session_config(mode, connect=connect, listen=listen, config_file=config_file))
        except Exception as e:  # zenoh.ZError: router not reachable yet
            if time.monotonic() > deadline:
                how = f" (or it refused the credentials of {os.fspath(config_file)})" if config_file else ""
                raise ConnectionError(f"cannot reach the zenoh router at {connect}{how}: "
                                      f"{zenoh_error_text(e)}") from None
            time.sleep(delay)
            delay = min(delay * 1.5, 0.5)


def open_node_session(who: str, connect: str, config_file: str | os.PathLike | None = None,
                      config_label: str = "zenoh config"):
    """A node's session, or (None, exit code) after a one-line error on stderr naming `who`: 2 for an unusable
    zenoh config file (`config_label` names where it came from), 1 for a router unreachable or refusing it.
    Returns (session, 0) on success."""
    try:
        return open_session(connect, config_file=config_file), 0
    except ConfigError as e:
        print(f"{who}: error: {config_label}: {e}", file=sys.stderr)
        return None, 2
    except ConnectionError as e:
        print(f"{who}: error: {e}", file=sys.stderr)
        return None, 1


def endpoint_host_port(endpoint: str) -> tuple[str, int]:
    """("127.0.0.1", 7447) from "tcp/127.0.0.1:7447"."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic", "ws") or ":" not in addr:
        raise ValueError(f"not a zenoh endpoint: {endpoint!r} (expected e.g. tcp/127.0.0.1:7447)")
    host, _, port = addr.rpartition(":")
    return host.strip("[]"), int(port.split("#")[0])


def wait_listening(endpoint: str, timeout_s: float = 10.0, alive: Callable[[], bool] | None = None) -> bool:
    """True once something accepts TCP connections at `endpoint`; False after timeout_s, or as soon as
    `alive()` (is the process meant to listen still running?) says False."""
    host, port = endpoint_host_port(endpoint)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if alive is not None and not alive():
            return False
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now (the OS's pick)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def is_put(sample) -> bool:
    """True for a liveliness token that appeared, False for one that went away."""
    import zenoh
    return sample.kind == zenoh.SampleKind.PUT


def close_all(session, entities) -> None:
    """Undeclare a node's publishers, subscribers, queryables and tokens, then close its session;
    a node shutting down never fails on an entity the router already dropped."""
    for e in entities:
        try:
            e.undeclare()
        except Exception:
            pass
    try:
        session.close()
    except Exception:
        pass
