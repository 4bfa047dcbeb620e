"""`--controller NAME`: a shipped controller, an entry point of group `dhn.controllers`, or `package.module:Class`.

A user's class (docs/INTERFACES.md, "Your own controller") is found by `controller_class`: `module:Class`
is imported with importlib (the module as `import` finds it: installed, or on PYTHONPATH); any other name
that is not a shipped one is looked up among the entry points of group ENTRY_POINT_GROUP. The class must
satisfy the controller interface (aggregator.interface.Controller: its methods, and `name` and
`uses_market` as class attributes). It is built as

    Class(p_max_kw=..., seed=..., objective=...)

with those of the three keywords (CONSTRUCTOR_KEYWORDS) its constructor names (all of them if it takes
`**kwargs`), and runs wrapped in `UserController`, which makes only the interface's calls and checks each
setpoint. Every refusal is a one-line ControllerError naming the option and the value.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import keyword
import math

from dhn.aggregator.choices import CONTROLLER_NAMES
from dhn.aggregator.interface import CONTROLLER_ATTRIBUTES, CONTROLLER_METHODS, RESUME_METHODS
from dhn.aggregator.state import ARBITRAGE_FEATURES, feature_columns
from dhn.bus.messages import MAX_STR, POWER_KW
from dhn.errors import DhnError

OPTION = "--controller"
ENTRY_POINT_GROUP = "dhn.controllers"
"""The entry-point group a package names its controllers in (pyproject: [project.entry-points."dhn.controllers"])."""
CONSTRUCTOR_KEYWORDS = ("p_max_kw", "seed", "objective")
"""What a user's constructor may take: the CHP's largest heat output (kW), the run's seed, "arbitrage" or "peak"."""
ARBITRAGE_ONLY = ("lmpc",)
"""Shipped controllers that plan on prices only (no peak objective)."""
NOT_RESUMABLE: dict[str, str] = {}
"""Shipped controllers `dhn swarm --resume` refuses, and why (none: every shipped one records its state)."""
INTERFACE_DOC = "docs/INTERFACES.md, 'Your own controller'"


class ControllerError(DhnError):
    """A `--controller` value that cannot run; the message names the option and the value."""


class ControllerNameError(ControllerError):
    """Neither a shipped controller, nor an entry point, nor a well-formed `package.module:Class`."""


class ControllerImportError(ControllerError):
    """The module of `package.module:Class` (or an entry point's) cannot be imported."""


class ControllerClassError(ControllerError):
    """The module has no such attribute, or it is not a class."""


class ControllerInterfaceError(ControllerError):
    """The class does not satisfy the controller interface (methods, attributes, constructor)."""


class ControllerObjectiveError(ControllerError):
    """The controller does not run the run's objective."""


class ControllerRuntimeError(ControllerError):
    """A user's controller failed to build, or returned what the interface does not allow."""


class ControllerResumeError(ControllerError):
    """The run's controller cannot be resumed (`dhn swarm --resume`)."""


def is_shipped(name: str) -> bool:
    return name in CONTROLLER_NAMES


def check_controller(name: str, objective: str) -> None:
    """ControllerError unless `name` is a controller that can run `objective` (a user's class: found and checked)."""
    if name in ARBITRAGE_ONLY and objective != "arbitrage":
        raise ControllerObjectiveError(f"{OPTION} {name}: plans on prices, it runs --objective arbitrage only "
                                       f"(got {objective!r})")
    if not is_shipped(name):
        controller_class(name)


def _is_dotted_name(text: str) -> bool:
    parts = text.split(".")
    return all(p.isidentifier() and not keyword.iskeyword(p) for p in parts)


def _first_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[0]}" if msg else type(e).__name__


def _from_module(name: str) -> object:
    """The object `package.module:Class` names (ControllerNameError, ControllerImportError, ControllerClassError)."""
    module_name, _, attr = name.partition(":")
    if not module_name or not attr or ":" in attr or not _is_dotted_name(module_name) or not _is_dotted_name(attr):
        raise ControllerNameError(f"{OPTION} {name}: expected PACKAGE.MODULE:CLASS (dotted Python names on each "
                                  "side of one colon)")
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # noqa: BLE001 (the user's module runs here: whatever it raises is a failed import)
        raise ControllerImportError(f"{OPTION} {name}: cannot import module {module_name!r} ({_first_line(e)})") \
            from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerClassError(f"{OPTION} {name}: module {module_name!r} has no class {attr!r}")
        obj = getattr(obj, part)
    return obj


def _from_entry_point(name: str) -> object:
    """The object the entry point `name` of ENTRY_POINT_GROUP names (ControllerNameError if there is none)."""
    found = [ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not found:
        hint = " (write PACKAGE.MODULE:CLASS, with a colon)" if "." in name and _is_dotted_name(name) else ""
        raise ControllerNameError(f"{OPTION} {name}: unknown controller{hint}: one of {', '.join(CONTROLLER_NAMES)}, "
                                  f"PACKAGE.MODULE:CLASS, or an entry point of group {ENTRY_POINT_GROUP}")
    ep = found[0]
    try:
        return ep.load()
    except Exception as e:  # noqa: BLE001 (the entry point's module runs here)
        raise ControllerImportError(f"{OPTION} {name}: cannot load entry point {ep.value!r} of group "
                                    f"{ENTRY_POINT_GROUP} ({_first_line(e)})") from None


def controller_class(name: str) -> type:
    """The user's class `name` stands for (not a shipped name), checked against the interface."""
    obj = _from_module(name) if ":" in name else _from_entry_point(name)
    if not inspect.isclass(obj):
        raise ControllerClassError(f"{OPTION} {name}: names a {type(obj).__name__}, not a class")
    problems = interface_problems(obj)
    if problems:
        raise ControllerInterfaceError(f"{OPTION} {name}: {obj.__name__} does not satisfy the controller interface "
                                       f"({INTERFACE_DOC}): {'; '.join(problems)}")
    return obj


def interface_problems(cls: type) -> list[str]:
    """What class `cls` lacks of the interface (aggregator.interface), as short phrases; [] when it has it all."""
    out = []
    missing = [m for m in CONTROLLER_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        out.append(f"missing methods {', '.join(missing)}")
    absent = [a for a in CONTROLLER_ATTRIBUTES if not hasattr(cls, a)]
    if absent:
        out.append(f"missing class attributes {', '.join(absent)}")
    name = getattr(cls, "name", "")
    if "name" not in absent and not (isinstance(name, str) and 0 < len(name) <= MAX_STR):
        out.append(f"name must be a str of 1 to {MAX_STR} characters, got {name!r}")
    if "uses_market" not in absent and not isinstance(cls.uses_market, bool):
        out.append(f"uses_market must be True or False, got {cls.uses_market!r}")
    try:
        feature_columns(tuple(getattr(cls, "features", ARBITRAGE_FEATURES)))
    except (TypeError, ValueError) as e:
        out.append(f"features: {e}")
    has = [m for m in RESUME_METHODS if callable(getattr(cls, m, None))]
    if len(has) == 1:
        out.append(f"{has[0]} without {next(m for m in RESUME_METHODS if m not in has)} (a resumable controller "
                   "has both)")
    try:
        constructor_keywords(cls)
    except TypeError as e:
        out.append(str(e))
    return out


def constructor_keywords(cls: type) -> tuple[str, ...]:
    """Those of CONSTRUCTOR_KEYWORDS the constructor of `cls` names (all with **kwargs); TypeError if it
    requires another argument."""
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):       # no signature to read (a class implemented in C): no arguments
        return ()
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return CONSTRUCTOR_KEYWORDS
    by_keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    names = tuple(k for k in CONSTRUCTOR_KEYWORDS if k in params and params[k].kind in by_keyword)
    required = [p.name for p in params.values() if p.default is p.empty and p.name not in names
                and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if required:
        raise TypeError(f"the constructor requires {', '.join(required)}; it may take only "
                        f"{', '.join(CONSTRUCTOR_KEYWORDS)}")
    return names


def make_user_controller(name: str, p_max_kw: float, seed: int, objective: str) -> UserController:
    """The user's controller `name` built for this run (`Class(p_max_kw=..., seed=..., objective=...)`)."""
    cls = controller_class(name)
    offered = {"p_max_kw": float(p_max_kw), "seed": int(seed), "objective": str(objective)}
    kwargs = {k: offered[k] for k in constructor_keywords(cls)}
    try:
        inner = cls(**kwargs)
    except Exception as e:  # noqa: BLE001 (the user's constructor runs here)
        raise ControllerRuntimeError(f"{OPTION} {name}: {cls.__name__}(...) raised {_first_line(e)}") from None
    return UserController(inner, name)


def resumable(name: str) -> bool:
    """Whether `dhn swarm --resume` can continue a run of controller `name`."""
    if is_shipped(name):
        return name not in NOT_RESUMABLE
    return all(callable(getattr(controller_class(name), m, None)) for m in RESUME_METHODS)


def check_resumable(name: str) -> None:
    """ControllerResumeError (one line) unless a run of controller `name` can be resumed."""
    if not resumable(name):
        raise _resume_refused(name)


def _resume_refused(name: str) -> ControllerResumeError:
    why = NOT_RESUMABLE.get(name, f"its class has no {' and '.join(RESUME_METHODS)} ({INTERFACE_DOC})")
    return ControllerResumeError(f"--resume: the run's controller {name!r} cannot be resumed: {why}")


def uses_market(name: str) -> bool:
    """Whether controller `name` runs the market (the agents bid) or leaves the buildings to their thermostats."""
    if is_shipped(name):
        return name != "default"
    return bool(controller_class(name).uses_market)


class UserController:
    """A user's controller as the run sees it: the interface's calls on it, each setpoint checked, and nothing
    else of the object (the journal's transition and policy tables belong to the shipped learners)."""

    def __init__(self, inner, ref: str):
        self.inner = inner
        self.ref = ref
        self.name = str(inner.name)
        self.uses_market = bool(inner.uses_market)
        self.features = tuple(getattr(inner, "features", ARBITRAGE_FEATURES))
        self.resumable = all(callable(getattr(inner, m, None)) for m in RESUME_METHODS)
        if callable(getattr(inner, "observe", None)):
            self.observe = inner.observe      # optional: the logic hands it each quarter's QuarterInfo

    def begin_day(self, ctx, x_day) -> None:
        self.inner.begin_day(ctx, x_day)

    def setpoint_kw(self, quarter: int, x) -> float | None:
        u = self.inner.setpoint_kw(quarter, x)
        if u is None and not self.uses_market:
            return None
        try:
            value = float(u)
        except (TypeError, ValueError):
            value = math.nan
        if not POWER_KW[0] <= value <= POWER_KW[1]:
            allowed = "" if self.uses_market else " or None"
            raise ControllerRuntimeError(f"{OPTION} {self.ref}: setpoint_kw(quarter={quarter}) returned {u!r}, "
                                         f"expected a power of {POWER_KW[0]:g} to {POWER_KW[1]:g} kW{allowed}")
        return value

    def end_quarter(self, quarter: int, x, u: float, power_kw: float, x_next) -> None:
        self.inner.end_quarter(quarter, x, u, power_kw, x_next)

    def end_day(self, peak_kw: float, x_next_day) -> None:
        self.inner.end_day(peak_kw, x_next_day)

    def to_state(self) -> dict:
        """The user's state (`to_state`), or {} for a controller that cannot resume (the journal still records
        every step's light state)."""
        return self.inner.to_state() if self.resumable else {}

    def load_state(self, state: dict) -> None:
        if not self.resumable:
            raise _resume_refused(self.ref)
        self.inner.load_state(state)
