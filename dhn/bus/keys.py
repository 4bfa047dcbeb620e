"""The protocol's key expressions under one prefix, and the building or concentrator a key names.

docs/PROTOCOL.md, "Key expressions", is the table of every key below.
"""
from __future__ import annotations

from dhn.bus.messages import MAX_BUILDINGS, BusError

DEFAULT_PREFIX = "dhn"


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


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
