"""The swarm's bus: zenoh session configuration, key expressions, msgpack codec and validation.

Everything here is light (zenoh, msgpack and the standard library; numpy is not needed), so the
agent processes can import it. docs/PROTOCOL.md documents every key expression and field;
`SCHEMAS` below is the machine-readable form of the same tables and what `decode` checks.

Payloads are msgpack maps with at least `v` (schema version, int), `kind` (str) and `t`
(simulated seconds since the start of the run, float). Floats are msgpack float64, so values
cross the bus bit-exactly (the swarm reproduces the in-process trajectory).
"""
from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time

import msgpack

from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C

VERSION = 1
DEFAULT_PREFIX = "dhn"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# One tokio worker thread per process for every zenoh runtime: a message is then received, handed
# to the Python callback and the reply written without hopping between threads. On a 2-core machine
# with 100 client processes this cuts the CPU per delivered message about four-fold.
# An explicit ZENOH_RUNTIME in the environment wins.
SINGLE_THREAD_RUNTIME = ("(rx: (handover: app), tx: (handover: app), net: (handover: app), "
                         "acc: (handover: app), app: (worker_threads: 1, max_blocking_threads: 2))")

log = logging.getLogger("dhn.bus")


# ---------------------------------------------------------------------------------------------- config
def env_default(name: str, default=None, cast=str):
    """Default of a node option from the environment variable DHN_<NAME> (docker-compose configuration)."""
    v = os.environ.get(f"DHN_{name}")
    if v is None or v == "":
        return default
    return cast(v)


ZENOH_CONFIG_ENV = "DHN_ZENOH_CONFIG"
"""Environment variable naming a node's zenoh config file (credentials, TLS; docs/SECURITY.md)."""


class ConfigError(ValueError):
    """A zenoh config file that cannot be read or is not a valid zenoh config."""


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
        c.insert_json5("transport/link/tx/lease", "30000")   # healthy sessions through it (tests/test_faults.py)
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
    import sys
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


def wait_listening(endpoint: str, timeout_s: float = 10.0) -> bool:
    """True once something accepts TCP connections at `endpoint`."""
    host, port = endpoint_host_port(endpoint)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------------------------- keys
class Keys:
    """Every key expression of the protocol under one prefix (docs/PROTOCOL.md)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX):
        p = prefix.strip("/")
        if not p or any(ch in p for ch in "*$?#"):
            raise ValueError(f"bad key prefix {prefix!r}")
        self.prefix = p
        self.readings = f"{p}/plant/readings"
        self.join = f"{p}/plant/join"
        self.plant_status = f"{p}/plant/status"
        self.setpoint = f"{p}/market/setpoint"
        self.clearing = f"{p}/market/clearing"
        self.aggregator_status = f"{p}/aggregator/status"
        self.bids = f"{p}/tcl/*/bid"
        self.valves = f"{p}/tcl/*/valve"
        self.alive_all = f"{p}/alive/**"
        self.alive_plant = f"{p}/alive/plant"
        self.alive_aggregator = f"{p}/alive/aggregator"
        self.alive_tcls = f"{p}/alive/tcl/*"
        self.concentrator_curves = f"{p}/concentrator/*/curve"
        self.concentrator_awards = f"{p}/concentrator/*/award"
        self.alive_concentrators = f"{p}/alive/concentrator/*"
        self._n = len(p.split("/"))

    def bid(self, building: int) -> str:
        return f"{self.prefix}/tcl/{building}/bid"

    def valve(self, building: int) -> str:
        return f"{self.prefix}/tcl/{building}/valve"

    def alive_tcl(self, building: int) -> str:
        return f"{self.prefix}/alive/tcl/{building}"

    @staticmethod
    def _chunk(name: str) -> str:
        if not name or any(ch in name for ch in "/*$?#"):
            raise ValueError(f"bad key chunk {name!r} (no '/', '*', '$', '?', '#')")
        return name

    def concentrator_curve(self, name: str) -> str:
        return f"{self.prefix}/concentrator/{self._chunk(name)}/curve"

    def concentrator_award(self, name: str) -> str:
        return f"{self.prefix}/concentrator/{self._chunk(name)}/award"

    def concentrator_clearing(self, name: str) -> str:
        return f"{self.prefix}/concentrator/{self._chunk(name)}/clearing"

    def alive_concentrator(self, name: str) -> str:
        return f"{self.prefix}/alive/concentrator/{self._chunk(name)}"

    def concentrator_of(self, key: str) -> str:
        """The name in `<prefix>/concentrator/<name>/...` or `<prefix>/alive/concentrator/<name>`."""
        parts = str(key).split("/")[self._n:]
        if len(parts) == 3 and parts[0] == "concentrator":
            return parts[1]
        if len(parts) == 3 and parts[:2] == ["alive", "concentrator"]:
            return parts[2]
        raise BusError(f"not a concentrator key: {key!r}")

    def alive_monitor(self, name: str) -> str:
        return f"{self.prefix}/alive/monitor/{name}"

    def building_of(self, key: str, n: int | None = None) -> int:
        """The building id in `<prefix>/tcl/<id>/...` or `<prefix>/alive/tcl/<id>`, written as `Keys.bid`
        writes it (decimal, no sign or leading zero) and below `n` (the receiver's number of buildings; None:
        MAX_BUILDINGS); BusError (a ValueError) otherwise."""
        parts = str(key).split("/")[self._n:]
        if len(parts) >= 2 and parts[0] == "tcl":
            s = parts[1]
        elif len(parts) == 3 and parts[0] == "alive" and parts[1] == "tcl":
            s = parts[2]
        else:
            raise BusError(f"no building id in key {_short(str(key))}")
        if not (s.isascii() and s.isdigit()) or (s[0] == "0" and s != "0") or len(s) > 9:
            raise BusError(f"bad building id {_short(s)} in key {_short(str(key))}")
        i = int(s)
        if i >= (MAX_BUILDINGS if n is None else n):
            raise BusError(f"building {i} of key {_short(str(key))} does not exist "
                           f"(n={MAX_BUILDINGS if n is None else n})")
        return i


# ---------------------------------------------------------------------------------------------- schemas
# Field types: "int", "float" (msgpack float64; an int is accepted and converted), "bool", "str",
# "map", "list[float]", "list[int]", "list[map]", "award" (a str of '1', '0', '-' per building);
# a trailing "?" allows nil (and a missing field, read as nil). Fields not in a table are ignored.
# Besides the type, every field has the limits below (RANGES, LENGTHS, ENUMS and the rules across
# fields in `validate`); docs/PROTOCOL.md, "Malformed messages", lists them.
COMMON = {"v": "int", "kind": "str", "t": "float"}
SCHEMAS: dict[str, dict[str, str]] = {
    "readings": {"k": "int", "time": "str", "day": "int", "quarter": "int", "quarter_start": "bool",
                 "final": "bool", "market": "bool", "n": "int", "unhosted": "list[int]",
                 "air_c": "list[float]", "outdoor_c": "float", "ground_c": "float", "wind_m_s": "float",
                 "solar_w_m2": "list[float]", "supply_c": "float", "return_c": "float",
                 "node_supply_c": "list[float]", "node_return_c": "list[float]",
                 "chp_kw": "float", "chp_delta_t_k": "float", "chp_supply_c": "float", "chp_return_c": "float",
                 "pump_head_kpa": "float", "violation_kh": "float", "cleared_k": "int", "cleared_priority": "float?",
                 "quarter_end": "map?"},
    "quarter_end": {"q": "int", "day": "int", "quarter": "int", "mean_kw": "float", "day_peak_kw": "float?"},
    "join": {"count": "int", "client": "str", "want": "list[int]?"},
    "join_reply": {"buildings": "list[map]", "n": "int", "dispatch_dt_s": "float", "plant_dt_s": "float",
                   "k": "int", "reason": "str?"},
    "building": {"id": "int", "design_heat_kw": "float", "nominal_supply_c": "float", "air_c": "float",
                 "valve_open": "bool"},
    "bid": {"k": "int", "id": "int", "mode": "str", "breaks": "list[float]", "levels": "list[float]"},
    "valve": {"k": "int", "id": "int", "open": "bool", "mode": "str"},
    "setpoint": {"k": "int", "day": "int", "quarter": "int", "market": "bool", "setpoint_kw": "float?",
                 "price_eur_mwh": "float", "lambda_eur_mwh": "float"},
    "clearing": {"k": "int", "priority": "float", "setpoint_kw": "float?", "flow_target_kg_s": "float",
                 "bids": "int", "missing": "int", "award": "award"},
    "curve": {"k": "int", "name": "str", "breaks": "list[float]", "levels": "list[float]", "bids": "int",
              "thermostat": "int", "missing": "int", "buildings": "int"},
    "award": {"k": "int", "name": "str", "buildings": "str", "award": "award"},
    "plant_status": {"state": "str", "k": "int", "n_steps": "int", "joined": "int", "n": "int"},
    "aggregator_status": {"state": "str", "k": "int", "controller": "str", "fits": "int"},
}
SUBSCHEMAS = ("quarter_end", "building")
"""Maps nested in other messages (readings.quarter_end, join_reply.buildings[])."""
BID_MODES = ("market", "thermostat")
VALVE_MODES = ("market", "thermostat")
PLANT_STATES = ("waiting", "running", "done", "stopped")
AGGREGATOR_STATES = ("waiting", "fitting", "running", "done")
CONTROLLERS = ("default", "random", "fqi")
AWARD_CHARS = frozenset("10-")

# ---------------------------------------------------------------------------------------------- limits
MAX_BUILDINGS = 100_000
"""The largest plant a receiver accepts: building ids are 0 .. n-1 with 1 <= n <= MAX_BUILDINGS."""
MAX_STEP = 2**31 - 1            # dispatch step indices k (a year at 1 s is 3.2e7)
MAX_DAY = 100_000               # day indices of a run
MAX_BID_BREAKS = 64             # breaks of one bid curve
MAX_MEASURED_NODES = 1024       # entries of node_supply_c / node_return_c
MAX_STR = 256                   # characters of a str field without its own limit
TEMP_C = (-60.0, 150.0)         # every temperature, C
TEMP_DIFF_K = (TEMP_C[0] - TEMP_C[1], TEMP_C[1] - TEMP_C[0])
PRIORITY = (0.0, 1.0)           # a cleared priority p* (aggregator/clearing.py: 0 or a break in (0, 1])
_BAND_K = COMFORT_MAX_C - COMFORT_MIN_C
BID_PRIORITY = (1.0 - (TEMP_C[1] - COMFORT_MIN_C) / _BAND_K, 1.0 - (TEMP_C[0] - COMFORT_MIN_C) / _BAND_K)
"""Bid breaks: the corner priority p_c = 1 - SoC is not clipped (agents/tcl.py), so any air temperature in
TEMP_C maps into this range (-129.5 .. 80.5 for the 19.5..20.5 C band); the clearing clips to [0, 1]."""
BUILDING_FLOW_KG_S = (0.0, 10.0)  # one building's flow (the substations cap it at 0.25 kg/s)
POWER_KW = (0.0, 1e7)           # CHP thermal powers and setpoints, kW (the paper's plant: 1100 kW)
PRICE_EUR_MWH = (-1e4, 1e4)     # day-ahead electricity price
THERMAL_PRICE_EUR_MWH = (-1e5, 1e5)
SIM_TIME_S = (0.0, 1e15)        # t
DT_S = (1e-3, 86400.0)          # plant step and dispatch interval, s
STEP, DAY, QUARTER = (0, MAX_STEP), (0, MAX_DAY), (0, 95)
BUILDING_ID, BUILDINGS, COUNT = (0, MAX_BUILDINGS - 1), (1, MAX_BUILDINGS), (0, MAX_BUILDINGS)

RANGES: dict[str, dict[str, tuple]] = {
    # numeric range [lo, hi] of each int and float field (of every entry of a list); NaN and inf are never in one
    "common": {"t": SIM_TIME_S},
    "readings": {"k": STEP, "day": DAY, "quarter": QUARTER, "n": BUILDINGS, "unhosted": BUILDING_ID, "air_c": TEMP_C,
                 "outdoor_c": TEMP_C, "ground_c": TEMP_C, "wind_m_s": (0.0, 100.0), "solar_w_m2": (0.0, 2000.0),
                 "supply_c": TEMP_C, "return_c": TEMP_C, "node_supply_c": TEMP_C, "node_return_c": TEMP_C,
                 "chp_kw": POWER_KW, "chp_delta_t_k": TEMP_DIFF_K, "chp_supply_c": TEMP_C, "chp_return_c": TEMP_C,
                 "pump_head_kpa": (0.0, 1e4), "violation_kh": (0.0, 1e15), "cleared_k": (-1, MAX_STEP),
                 "cleared_priority": PRIORITY},
    "quarter_end": {"q": (0, 96 * MAX_DAY + 95), "day": DAY, "quarter": QUARTER, "mean_kw": POWER_KW,
                    "day_peak_kw": POWER_KW},
    "join": {"count": COUNT, "want": BUILDING_ID},
    "join_reply": {"n": BUILDINGS, "dispatch_dt_s": DT_S, "plant_dt_s": DT_S, "k": STEP},
    "building": {"id": BUILDING_ID, "design_heat_kw": (0.0, 1e5), "nominal_supply_c": TEMP_C, "air_c": TEMP_C},
    "bid": {"k": STEP, "id": BUILDING_ID, "breaks": BID_PRIORITY, "levels": BUILDING_FLOW_KG_S},
    "valve": {"k": STEP, "id": BUILDING_ID},
    "setpoint": {"k": STEP, "day": DAY, "quarter": QUARTER, "setpoint_kw": POWER_KW, "price_eur_mwh": PRICE_EUR_MWH,
                 "lambda_eur_mwh": THERMAL_PRICE_EUR_MWH},
    "clearing": {"k": STEP, "priority": PRIORITY, "setpoint_kw": POWER_KW,
                 "flow_target_kg_s": (0.0, BUILDING_FLOW_KG_S[1] * MAX_BUILDINGS), "bids": COUNT, "missing": COUNT},
    "award": {"k": STEP},
    "curve": {"k": STEP, "breaks": BID_PRIORITY, "levels": (0.0, BUILDING_FLOW_KG_S[1] * MAX_BUILDINGS),
              "bids": COUNT, "thermostat": COUNT, "missing": COUNT, "buildings": BUILDINGS},
    "plant_status": {"k": STEP, "n_steps": STEP, "joined": COUNT, "n": BUILDINGS},
    "aggregator_status": {"k": STEP, "fits": (0, MAX_STEP)},
}
LENGTHS: dict[str, dict[str, tuple[int, int]]] = {
    # (fewest, most) entries of a list or characters of a str (str fields not listed: 0 .. MAX_STR)
    "readings": {"time": (1, 32), "unhosted": (0, MAX_BUILDINGS), "air_c": (1, MAX_BUILDINGS), "solar_w_m2": (4, 4),
                 "node_supply_c": (1, MAX_MEASURED_NODES), "node_return_c": (1, MAX_MEASURED_NODES)},
    "join": {"want": (0, MAX_BUILDINGS)},
    "join_reply": {"buildings": (0, MAX_BUILDINGS), "reason": (0, 1024)},
    "bid": {"breaks": (0, MAX_BID_BREAKS), "levels": (1, MAX_BID_BREAKS + 1)},
    "clearing": {"award": (1, MAX_BUILDINGS)},
    "curve": {"name": (1, 64), "breaks": (0, MAX_BUILDINGS), "levels": (1, MAX_BUILDINGS + 1)},
    "award": {"name": (1, 64), "buildings": (1, 16 * MAX_BUILDINGS), "award": (1, MAX_BUILDINGS)},
}
ENUMS: dict[str, dict[str, tuple[str, ...]]] = {
    "bid": {"mode": BID_MODES}, "valve": {"mode": VALVE_MODES}, "plant_status": {"state": PLANT_STATES},
    "aggregator_status": {"state": AGGREGATOR_STATES, "controller": CONTROLLERS},
}
SIZE_MARGIN_BYTES = 64 * 1024
BYTES_PER_BUILDING = {"readings": 64, "clearing": 2, "join_reply": 128, "curve": 18, "award": 18}
"""Payload size limit: SIZE_MARGIN_BYTES plus, for the kinds that grow with the plant, an allowance per
building (readings: 9 bytes of air_c and at most 5 of unhosted per building; clearing: 1 award character;
join_reply: about 90 bytes per building map), so readings for 10,000 buildings (about 90 kB) pass
with a 0.7 MB limit. Receivers that know n use it; otherwise n = MAX_BUILDINGS, then the message's own n."""


def max_payload_bytes(kind: str, n: int | None = None) -> int:
    """The largest payload of `kind` a receiver accepts, for a plant of n buildings (None: not known)."""
    return SIZE_MARGIN_BYTES + BYTES_PER_BUILDING.get(kind, 0) * (MAX_BUILDINGS if n is None else max(int(n), 0))


class BusError(ValueError):
    """A payload that is not a valid message of the expected kind."""


class _Bad(Exception):
    pass


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _tname(v) -> str:
    return "nil" if v is None else type(v).__name__


def _c_float(lo, hi):
    def c(v):
        if type(v) is int:
            v = float(v)
        elif type(v) is not float:
            raise _Bad(f"got {_tname(v)}")
        if lo <= v <= hi:
            return v
        raise _Bad(f"got {v!r}, outside [{lo:g}, {hi:g}]" if v == v else "got NaN")
    return c


def _c_int(lo, hi):
    def c(v):
        if type(v) is not int:
            raise _Bad(f"got {_tname(v)}")
        if lo <= v <= hi:
            return v
        raise _Bad(f"got {v}, outside [{lo}, {hi}]")
    return c


def _c_type(t):
    def c(v):
        if type(v) is t:
            return v
        raise _Bad(f"got {_tname(v)}")
    return c


def _c_str(lmin, lmax, enum):
    allowed = frozenset(enum) if enum else None

    def c(v):
        if type(v) is not str:
            raise _Bad(f"got {_tname(v)}")
        if allowed is not None:
            if v in allowed:
                return v
            raise _Bad(f"got {_short(v)}, not one of {', '.join(enum)}")
        if lmin <= len(v) <= lmax:
            return v
        raise _Bad(f"{len(v)} characters, not {lmin}..{lmax}")
    return c


def _len_ok(v, lmin, lmax) -> None:
    if type(v) is not list:
        raise _Bad(f"got {_tname(v)}")
    if not lmin <= len(v) <= lmax:
        raise _Bad(f"{len(v)} entries, not {lmin}..{lmax}")


def _c_list_float(lo, hi, lmin, lmax):
    def c(v):
        _len_ok(v, lmin, lmax)
        out = []
        for j, x in enumerate(v):
            if type(x) is int:
                x = float(x)
            elif type(x) is not float:
                raise _Bad(f"entry {j}: got {_tname(x)}")
            if not lo <= x <= hi:
                raise _Bad(f"entry {j}: got {x!r}, outside [{lo:g}, {hi:g}]" if x == x else f"entry {j}: got NaN")
            out.append(x)
        return out
    return c


def _c_list_int(lo, hi, lmin, lmax):
    def c(v):
        _len_ok(v, lmin, lmax)
        for j, x in enumerate(v):
            if type(x) is not int:
                raise _Bad(f"entry {j}: got {_tname(x)}")
            if not lo <= x <= hi:
                raise _Bad(f"entry {j}: got {x}, outside [{lo}, {hi}]")
        return v
    return c


def _c_list_map(lmin, lmax):
    def c(v):
        _len_ok(v, lmin, lmax)
        for j, x in enumerate(v):
            if type(x) is not dict:
                raise _Bad(f"entry {j}: got {_tname(x)}")
        return v
    return c


def _c_award(lmin, lmax):
    def c(v):
        if type(v) is not str:
            raise _Bad(f"got {_tname(v)}")
        if not lmin <= len(v) <= lmax:
            raise _Bad(f"{len(v)} characters, not {lmin}..{lmax}")
        if v.strip("10-"):
            raise _Bad("characters other than '1', '0', '-'")
        return v
    return c


def _compile(kind: str, fields: dict[str, str]) -> list[tuple]:
    """(field, type, lo, hi, fewest, most, enum, nil allowed, full checker, spec) per field of `kind`."""
    rng = {**RANGES["common"], **RANGES.get(kind, {})}
    lens = LENGTHS.get(kind, {})
    enums = ENUMS.get(kind, {})
    out = []
    for f, spec in fields.items():
        opt = spec.endswith("?")
        t = spec.rstrip("?")
        lo = hi = None
        if t in ("int", "float", "list[int]", "list[float]"):
            if f not in rng:
                raise AssertionError(f"bus schema {kind}.{f}: no range")   # every number has one
            lo, hi = rng[f]
            if t.endswith("float"):
                lo, hi = float(lo), float(hi)
        lmin, lmax = lens.get(f, (0, MAX_STR if t == "str" else MAX_BUILDINGS))
        enum = enums.get(f)
        if t == "float":
            check = _c_float(lo, hi)
        elif t == "int":
            check = _c_int(lo, hi)
        elif t == "bool":
            check = _c_type(bool)
        elif t == "str":
            check = _c_str(lmin, lmax, enum)
        elif t == "map":
            check = _c_type(dict)
        elif t == "list[float]":
            check = _c_list_float(lo, hi, lmin, lmax)
        elif t == "list[int]":
            check = _c_list_int(lo, hi, lmin, lmax)
        elif t == "list[map]":
            check = _c_list_map(lmin, lmax)
        elif t == "award":
            check = _c_award(lmin, lmax)
        else:
            raise AssertionError(f"bus schema {kind}.{f}: unknown type {spec!r}")
        out.append((f, t, lo, hi, lmin, lmax, enum, opt, check, spec))
    return out


_MISSING = object()


def _fast_path(kind: str, compiled) -> object:
    """A function m -> None when every field of `kind` has exactly its type and is within its limits (what
    the nodes send), else the name of the first field that is not: `_apply` then converts it (an int in a
    float field, a missing nil field) or rejects it with its message. Generated from the tables above, so a
    message costs no function call per field (the agents decode a readings message every dispatch step)."""
    src = ["def fast(m, _M=_MISSING, float=float, int=int, bool=bool, str=str, dict=dict, list=list, len=len):"]
    env = {"_MISSING": _MISSING}
    for j, (f, t, lo, hi, lmin, lmax, enum, opt, _check, _spec) in enumerate(compiled):
        F = repr(f)
        src.append(f"    v = m.get({F}, _M)")
        ind = "    "
        if opt:
            src.append("    if v is not None:")
            ind = "        "
        py = {"float": "float", "int": "int", "bool": "bool", "str": "str", "map": "dict",
              "award": "str"}.get(t, "list")
        cond = [f"v.__class__ is not {py}"]
        if t in ("float", "int"):     # (not a chained comparison: each one then runs specialised, NaN fails)
            cond.append(f"not (v >= {lo!r} and v <= {hi!r})")
        elif t == "str" and enum:
            env[f"E{j}"] = frozenset(enum)
            cond.append(f"v not in E{j}")
        elif t in ("str", "award") or t.startswith("list"):
            cond.append(f"not {lmin!r} <= len(v) <= {lmax!r}")
        if t == "award":
            cond.append("v.strip('10-')")
        src.append(f"{ind}if {' or '.join(cond)}:")
        src.append(f"{ind}    return {F}")
        if t.startswith("list"):
            el = {"list[float]": "float", "list[int]": "int", "list[map]": "dict"}[t]
            ok = f"x.__class__ is {el}" + (f" and x >= {lo!r} and x <= {hi!r}" if lo is not None else "")
            src += [f"{ind}for x in v:", f"{ind}    if {ok}:", f"{ind}        continue", f"{ind}    return {F}"]
    src.append("    return None")
    exec("\n".join(src), env)   # noqa: S102 (generated from the constant tables above, no input)
    return env["fast"]


# v and kind are checked first, by validate itself
_COMPILED = {kind: _compile(kind, {"t": COMMON["t"], **fields}) for kind, fields in SCHEMAS.items()
             if kind not in SUBSCHEMAS}
_COMPILED_SUB = {kind: _compile(kind, SCHEMAS[kind]) for kind in SUBSCHEMAS}
_FAST = {kind: _fast_path(kind, c) for kind, c in {**_COMPILED, **_COMPILED_SUB}.items()}


def _apply(m: dict, kind: str, compiled) -> None:
    """Check every field of `kind` in m: the fast path, else each field's full checker (converting ints in
    float fields, reading a missing nil field as nil, or raising BusError with the reason)."""
    if _FAST[kind](m) is None:
        return
    for f, _t, _lo, _hi, _lmin, _lmax, _enum, opt, check, spec in compiled:
        v = m.get(f)
        if v is None:
            if opt:
                m[f] = None
                continue
            raise BusError(f"{kind}: missing field {f!r}" if f not in m else f"{kind}.{f}: expected {spec}, got nil")
        try:
            r = check(v)
        except _Bad as e:
            raise BusError(f"{kind}.{f}: expected {spec}, {e}") from None
        if r is not v:
            m[f] = r


def _bad(msg: str):
    raise BusError(msg)


def validate(m, kind: str, n: int | None = None) -> dict:
    """Check a decoded message against SCHEMAS[kind] and its limits (in place: ints in float fields become
    floats). `n`: the receiver's number of buildings, when it knows it (readings.n and plant_status.n must
    equal it, a clearing's award must hold n entries, bid and valve ids and a join's wanted ids must be below
    it)."""
    if type(m) is not dict:
        raise BusError(f"{kind}: payload is not a msgpack map")
    v = m.get("v")
    if type(v) is not int or v != VERSION:
        raise BusError(f"{kind}: schema version {_short(v)}, expected {VERSION}")
    if m.get("kind") != kind:
        raise BusError(f"{kind}: kind {_short(m.get('kind'))}")
    _apply(m, kind, _COMPILED[kind])
    if kind == "readings":
        nb = m["n"]
        if len(m["air_c"]) != nb:
            _bad(f"readings: air_c holds {len(m['air_c'])} values, n is {nb}")
        if n is not None and nb != n:
            _bad(f"readings: n={nb}, the receiver's plant has {n} buildings")
        u = m["unhosted"]
        if u and (len(u) > nb or max(u) >= nb):
            _bad("readings: unhosted holds ids outside 0..n-1")
        ck = m["cleared_k"]
        if ck >= m["k"] or (ck < 0) != (m["cleared_priority"] is None):
            _bad("readings: cleared_k must be an earlier step (-1: none yet, then cleared_priority is nil)")
        if m["quarter_end"] is not None:
            _validate_sub(m["quarter_end"], "quarter_end")
    elif kind == "bid":
        br, lv = m["breaks"], m["levels"]
        if len(lv) != len(br) + 1 or any(b2 < b1 for b1, b2 in zip(br, br[1:])) \
                or any(l2 > l1 for l1, l2 in zip(lv, lv[1:])):
            _bad("bid: breaks must ascend and levels (one more) must be non-increasing, >= 0")
        if m["mode"] == "thermostat" and (br or lv[0] != 0.0):
            _bad("bid: a thermostat bid has breaks [] and levels [0.0]")
        if n is not None and m["id"] >= n:
            _bad(f"bid: building {m['id']} does not exist (n={n})")
    elif kind == "curve":
        br, lv = m["breaks"], m["levels"]
        if len(lv) != len(br) + 1 or any(b2 < b1 for b1, b2 in zip(br, br[1:])) \
                or any(l2 > l1 for l1, l2 in zip(lv, lv[1:])):
            _bad("curve: breaks must ascend and levels (one more) must be non-increasing, >= 0")
        if m["bids"] + m["missing"] > m["buildings"] or (n is not None and m["buildings"] > n):
            _bad("curve: bids + missing at most its buildings, at most the plant's")
    elif kind == "award":
        if n is not None and len(m["award"]) > n:
            _bad(f"award: {len(m['award'])} entries for a plant of {n}")
    elif kind == "valve":
        if n is not None and m["id"] >= n:
            _bad(f"valve: building {m['id']} does not exist (n={n})")
    elif kind == "clearing":
        aw = m["award"]
        na = len(aw)
        if n is not None and na != n:
            _bad(f"clearing: award holds {na} entries, the receiver's plant has {n} buildings")
        no_award = aw.count("-") == na       # hierarchical clearing: the agents apply the priority themselves
        if (m["bids"] != na - aw.count("-") and not no_award) or m["bids"] + m["missing"] > na:
            _bad("clearing: bids must count the award's market entries, bids + missing at most n")
        if m["flow_target_kg_s"] > BUILDING_FLOW_KG_S[1] * na:
            _bad("clearing: flow_target_kg_s above n buildings' largest flow")
    elif kind == "join_reply":
        nb = m["n"]
        bs = m["buildings"]
        if len(bs) > nb:
            _bad("join_reply: more buildings than n")
        ids = set()
        for b in bs:
            _validate_sub(b, "building")
            if b["id"] >= nb:
                _bad(f"join_reply: building {b['id']} does not exist (n={nb})")
            ids.add(b["id"])
        if len(ids) != len(bs):
            _bad("join_reply: a building given twice")
        if m["plant_dt_s"] > m["dispatch_dt_s"]:
            _bad("join_reply: plant_dt_s longer than dispatch_dt_s")
    elif kind == "join":
        w = m["want"]
        if n is not None and w and max(w) >= n:
            _bad(f"join: building {max(w)} wanted does not exist (n={n})")
    elif kind == "plant_status":
        if m["joined"] > m["n"] or m["k"] > m["n_steps"]:
            _bad("plant_status: joined must be at most n, k at most n_steps")
        if n is not None and m["n"] != n:
            _bad(f"plant_status: n={m['n']}, the receiver's plant has {n} buildings")
    return m


def _validate_sub(m, kind: str) -> None:
    if type(m) is not dict:
        raise BusError(f"{kind}: not a map")
    _apply(m, kind, _COMPILED_SUB[kind])
    if kind == "quarter_end":
        if m["q"] != 96 * m["day"] + m["quarter"] or (m["day_peak_kw"] is None) != (m["quarter"] != 95):
            _bad("quarter_end: q must be 96 day + quarter, day_peak_kw given on quarter 95 only")


def encode(kind: str, t: float, **fields) -> bytes:
    """A message of `kind` at simulated time `t` (s since the run's start) as msgpack bytes."""
    m = {"v": VERSION, "kind": kind, "t": float(t)}
    m.update(fields)
    return msgpack.packb(m, use_bin_type=True)


_MAX_BYTES = {kind: max_payload_bytes(kind) for kind in SCHEMAS}


def decode(payload, kind: str, n: int | None = None) -> dict:
    """msgpack bytes (or a zenoh ZBytes) -> validated dict; raises BusError (and nothing else).

    `n`: the receiver's number of buildings, when it knows it: the size limit and the checks of
    `validate` use it."""
    try:
        size = len(payload)
    except TypeError:
        raise BusError(f"{kind}: no payload ({_tname(payload)})") from None
    limit = _MAX_BYTES[kind] if n is None else max_payload_bytes(kind, n)
    if size > limit:
        raise BusError(f"{kind}: payload of {size} bytes, more than the {limit} allowed")
    if hasattr(payload, "to_bytes"):
        payload = payload.to_bytes()
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:
        raise BusError(f"{kind}: not msgpack ({type(e).__name__})") from None
    validate(m, kind, n)
    if n is None and kind in BYTES_PER_BUILDING:
        own = len(m["award"]) if kind in ("clearing", "award") else m["buildings"] if kind == "curve" else m["n"]
        if size > max_payload_bytes(kind, own):
            raise BusError(f"{kind}: payload of {size} bytes, more than the {max_payload_bytes(kind, own)} "
                           f"allowed for {own} buildings")
    return m


class Malformed:
    """Counts dropped messages per kind and logs the first of each kind (thread safe)."""

    def __init__(self, node: str):
        self.node = node
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def drop(self, kind: str, err: Exception | str) -> None:
        with self._lock:
            n = self.counts.get(kind, 0) + 1
            self.counts[kind] = n
        if n == 1:
            log.warning("%s: dropped a malformed %s message (%s); further ones of this kind are only counted",
                        self.node, kind, err)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())


def safe_callback(fn, malformed: Malformed, kind: str):
    """Wrap a zenoh callback: a BusError (or any other error) drops and counts the message, never raises.

    A BusError is a malformed message (counted under `kind`); any other exception is a bug in the
    handler, counted under "<kind> (handler error)" and logged once with its traceback."""
    def cb(sample):
        try:
            fn(sample)
        except BusError as e:
            malformed.drop(kind, e)
        except Exception as e:  # a node must never crash on a message
            if malformed.counts.get(f"{kind} (handler error)", 0) == 0:
                log.exception("%s: error while handling a %s message", malformed.node, kind)
            malformed.drop(f"{kind} (handler error)", f"{type(e).__name__}: {e}")
    return cb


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
