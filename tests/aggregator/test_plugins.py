"""`--controller NAME`: a user's class (`package.module:Class`, or an entry point of group `dhn.controllers`) runs
through the public controller interface in `dhn simulate`, the sweep and the swarm; every refusal is one line."""
from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import os
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pytest

from dhn.aggregator.controllers import DefaultController, FqiArbitrage, FqiPeak, RandomController
from dhn.aggregator.factory import make_controller
from dhn.aggregator.interface import CONTROLLER_ATTRIBUTES, CONTROLLER_METHODS, RESUME_METHODS, Controller, Resumable
from dhn.aggregator.journal import STATE_KIND, snapshot
from dhn.aggregator.learned_mpc import LearnedMpcController
from dhn.aggregator.peak import FqiPeakQuarter
from dhn.aggregator.plugins import (
    ENTRY_POINT_GROUP,
    ControllerClassError,
    ControllerError,
    ControllerImportError,
    ControllerInterfaceError,
    ControllerNameError,
    ControllerObjectiveError,
    ControllerResumeError,
    ControllerRuntimeError,
    UserController,
    check_controller,
    controller_class,
    interface_problems,
    resumable,
    uses_market,
)
from dhn.aggregator.rule import RuleController
from dhn.bus.messages import decode, encode
from dhn.engine.config import InputError, RunConfig
from dhn.engine.inprocess import LocalLoop
from dhn.engine.simulate import simulate
from dhn.errors import DhnError
from dhn.launch.swarm import SwarmOptions, swarm
from dhn.launch.sweep import SpecError, load_spec, validate
from dhn.plant_sim.catalog import load_data_and_scenario
from dhn.plant_sim.plant import Plant
from dhn.records import unpack

REPO = Path(__file__).resolve().parents[2]


def load_default_scenario(n: int):
    """The embedded default data's scenario of n buildings."""
    return load_data_and_scenario(None, None, n)[1]

CONTROLLERS_PY = '''
import numpy as np


class CheapHeat:
    """Full power in the cheaper half of the day's quarter-hours, a fifth of it in the others."""

    name = "cheap-heat"
    uses_market = True

    def __init__(self, p_max_kw, seed=0):
        self.p_max_kw = p_max_kw
        self.seed = seed
        self.cheap = np.zeros(96, bool)
        self.quarters = 0

    def begin_day(self, ctx, x_day):
        self.cheap = ctx.lam_eur_mwh <= np.median(ctx.lam_eur_mwh)

    def setpoint_kw(self, quarter, x):
        return self.p_max_kw * (1.0 if self.cheap[quarter] else 0.2)

    def end_quarter(self, quarter, x, u, power_kw, x_next):
        self.quarters += 1

    def end_day(self, peak_kw, x_next_day):
        pass


class Resumable(CheapHeat):
    def to_state(self):
        return {"cheap": self.cheap, "quarters": self.quarters}

    def load_state(self, state):
        self.cheap, self.quarters = state["cheap"], state["quarters"]


class Idle:
    """Not a controller (no name, no setpoint): the begin_day of Thermostats and NoEnd."""

    def begin_day(self, ctx, x_day):
        pass


class Thermostats(Idle):
    """No market: every building on its thermostat, as the default controller."""

    name = "thermostats"
    uses_market = False

    def setpoint_kw(self, quarter, x):
        return None

    def end_quarter(self, quarter, x, u, power_kw, x_next):
        pass

    def end_day(self, peak_kw, x_next_day):
        pass


class Nameless(Thermostats):
    name = None


class NeedsMore(Thermostats):
    def __init__(self, p_max_kw, horizon):
        pass


class HalfResumable(Thermostats):
    def to_state(self):
        return {}


class BadFeatures(Thermostats):
    features = ("mean_air_c",)


class Everything(Thermostats):
    features = ("quarter_hour", "mean_air_c", "outdoor_c", "supply_c", "return_c")

    def __init__(self, **kwargs):
        self.kwargs = kwargs


class Broken(Thermostats):
    def __init__(self):
        raise RuntimeError("no licence")


class NoEnd(Idle):
    name = "no-end"
    uses_market = True

    def setpoint_kw(self, quarter, x):
        return 0.0


def not_a_class():
    pass
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch) -> str:
    """The name of a fresh module holding the controllers above, importable in this process."""
    name = f"user_ctl_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(CONTROLLERS_PY)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name
    sys.modules.pop(name, None)


def _one_line(e: BaseException, *words: str) -> None:
    msg = str(e)
    assert "\n" not in msg and msg.startswith("--"), msg
    for w in words:
        assert w in msg, (w, msg)


# ---------------------------------------------------------------------------------------------- the interface
def test_the_shipped_controllers_satisfy_the_interface():
    for cls in (DefaultController, RandomController, RuleController, FqiArbitrage, FqiPeak, FqiPeakQuarter,
                LearnedMpcController):
        assert interface_problems(cls) == [], cls
    for ctl in (DefaultController(), RandomController(0), RuleController(1000.0, "arbitrage"),
                FqiArbitrage(1000.0, 0)):
        assert isinstance(ctl, Controller) and isinstance(ctl, Resumable)
    for m in CONTROLLER_METHODS + RESUME_METHODS:
        assert hasattr(Controller, m) or hasattr(Resumable, m)
    assert set(CONTROLLER_ATTRIBUTES) <= set(Controller.__annotations__)


def test_a_user_class_is_found_checked_and_built(user_module):
    scenario = load_default_scenario(4)
    name = f"{user_module}:CheapHeat"
    check_controller(name, "arbitrage")
    assert controller_class(name).__name__ == "CheapHeat"
    ctl = make_controller(name, "arbitrage", scenario, 3)
    assert isinstance(ctl, UserController) and isinstance(ctl, Controller)
    assert (ctl.name, ctl.uses_market, ctl.inner.seed) == ("cheap-heat", True, 3)
    assert ctl.inner.p_max_kw == scenario.chp.max_thermal_kw
    assert not hasattr(ctl, "tuples") and not hasattr(ctl, "model") and not hasattr(ctl, "observe")
    every = make_controller(f"{user_module}:Everything", "peak", scenario, 5)
    assert every.inner.kwargs == {"p_max_kw": scenario.chp.max_thermal_kw, "seed": 5, "objective": "peak"}
    assert every.features[-1] == "return_c"
    assert uses_market(name) and not uses_market(f"{user_module}:Thermostats")


@pytest.mark.parametrize("suffix, error, words", [
    (":NoEnd", ControllerInterfaceError, ["missing methods end_quarter, end_day"]),
    (":Nameless", ControllerInterfaceError, ["name must be a str"]),
    (":NeedsMore", ControllerInterfaceError, ["requires horizon"]),
    (":HalfResumable", ControllerInterfaceError, ["to_state without load_state"]),
    (":BadFeatures", ControllerInterfaceError, ["features"]),
    (":Missing", ControllerClassError, ["has no class 'Missing'"]),
    (":not_a_class", ControllerClassError, ["function, not a class"]),
    (":np", ControllerClassError, ["module, not a class"]),
    (".CheapHeat", ControllerNameError, ["unknown controller", "with a colon"]),
    (":", ControllerNameError, ["PACKAGE.MODULE:CLASS"]),
    (":Cheap:Heat", ControllerNameError, ["PACKAGE.MODULE:CLASS"]),
    (":9lives", ControllerNameError, ["PACKAGE.MODULE:CLASS"]),
])
def test_a_bad_user_class_is_one_line_naming_it(user_module, suffix, error, words):
    name = user_module + suffix
    with pytest.raises(error) as e:
        check_controller(name, "arbitrage")
    assert isinstance(e.value, ControllerError) and isinstance(e.value, DhnError) and e.value.exit_code == 2
    _one_line(e.value, "--controller", name, *words)


@pytest.mark.parametrize("name, error", [
    ("no_such_module_here:Ctl", ControllerImportError), (":Ctl", ControllerNameError),
    ("a-b:Ctl", ControllerNameError), ("class:Ctl", ControllerNameError), ("bogus", ControllerNameError),
])
def test_names_that_do_not_resolve(name, error):
    with pytest.raises(error) as e:
        check_controller(name, "arbitrage")
    _one_line(e.value, "--controller", name)


def test_lmpc_runs_arbitrage_only():
    check_controller("lmpc", "arbitrage")
    with pytest.raises(ControllerObjectiveError) as e:
        check_controller("lmpc", "peak")
    _one_line(e.value, "--controller lmpc", "arbitrage")


def test_a_failing_constructor_is_one_line(user_module):
    with pytest.raises(ControllerRuntimeError) as e:
        make_controller(f"{user_module}:Broken", "arbitrage", load_default_scenario(4), 0)
    _one_line(e.value, "RuntimeError: no licence")


def test_entry_points_of_the_group_name_controllers(user_module, monkeypatch):
    eps = [importlib.metadata.EntryPoint("cheap", f"{user_module}:CheapHeat", ENTRY_POINT_GROUP),
           importlib.metadata.EntryPoint("ghost", "no_such_module_here:Ctl", ENTRY_POINT_GROUP),
           importlib.metadata.EntryPoint("fqi", f"{user_module}:CheapHeat", ENTRY_POINT_GROUP)]
    asked = []

    def entry_points(**kw):
        asked.append(kw)
        return [ep for ep in eps if ep.group == kw.get("group")]
    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    assert controller_class("cheap").__name__ == "CheapHeat"
    assert asked == [{"group": ENTRY_POINT_GROUP}]
    ctl = make_controller("cheap", "arbitrage", load_default_scenario(4), 0)
    assert ctl.name == "cheap-heat"
    assert isinstance(make_controller("fqi", "arbitrage", load_default_scenario(4), 0), FqiArbitrage)  # shipped first
    with pytest.raises(ControllerImportError) as e:
        check_controller("ghost", "arbitrage")
    _one_line(e.value, "--controller ghost", "entry point", "no_such_module_here")
    with pytest.raises(ControllerNameError) as e:
        check_controller("unlisted", "arbitrage")
    _one_line(e.value, "--controller unlisted", ENTRY_POINT_GROUP)


def test_the_wrapper_checks_setpoints_and_forwards_observe(user_module):
    scenario = load_default_scenario(4)
    ctl = make_controller(f"{user_module}:CheapHeat", "arbitrage", scenario, 0)
    ctl.begin_day(type("Ctx", (), {"lam_eur_mwh": np.arange(96.0)})(), np.zeros(2))
    assert ctl.setpoint_kw(0, np.zeros(4)) == scenario.chp.max_thermal_kw
    for bad in (None, float("nan"), -1.0, "x"):
        ctl.inner.setpoint_kw = lambda q, x, bad=bad: bad
        with pytest.raises(ControllerRuntimeError) as e:
            ctl.setpoint_kw(5, np.zeros(4))
        _one_line(e.value, "setpoint_kw(quarter=5)")
    free = make_controller(f"{user_module}:Thermostats", "arbitrage", scenario, 0)
    assert free.setpoint_kw(0, np.zeros(4)) is None

    class Watching:
        name, uses_market, seen = "w", True, []
        def observe(self, info): self.seen.append(info)
    w = UserController(Watching(), "m:Watching")
    w.observe("info")
    assert Watching.seen == ["info"]


def test_resume_needs_to_state_and_load_state(user_module, tmp_path):
    assert all(resumable(n) for n in ("default", "random", "rule", "fqi", "lmpc"))   # lmpc: its own to_state
    assert resumable(f"{user_module}:Resumable") and not resumable(f"{user_module}:CheapHeat")
    scenario = load_default_scenario(4)
    ok = make_controller(f"{user_module}:Resumable", "arbitrage", scenario, 0)
    ok.inner.quarters = 7
    again = make_controller(f"{user_module}:Resumable", "arbitrage", scenario, 0)
    again.load_state(ok.to_state())
    assert again.inner.quarters == 7
    plain = make_controller(f"{user_module}:CheapHeat", "arbitrage", scenario, 0)
    assert plain.to_state() == {}          # the journal still records the step
    with pytest.raises(ControllerResumeError) as e:
        plain.load_state({})
    _one_line(e.value, "--resume", "CheapHeat", "to_state")
    name = f"{user_module}:CheapHeat"
    cfg = RunConfig(controller=name, objective="arbitrage", days=1, start=dt.date(2014, 1, 1),
                    out=tmp_path / "run", buildings=4, progress=False)
    with pytest.raises(ControllerResumeError) as e:
        swarm(cfg, SwarmOptions(), resume=True)     # refused before any process starts
    _one_line(e.value, "--resume", name, "cannot be resumed")
    assert not (tmp_path / "run").exists()


def test_lmpc_is_built_by_make_controller():
    inputs, scenario = load_data_and_scenario(None, None, 4)
    ctl = make_controller("lmpc", "arbitrage", scenario, 0, inputs=inputs, start_row=96, band_c=(19.0, 21.0))
    assert isinstance(ctl, LearnedMpcController) and ctl.band_c == (19.0, 21.0)
    assert ctl.p_max_kw == scenario.chp.max_thermal_kw


def test_the_journal_records_the_light_state_of_lmpc_and_user_controllers(user_module):
    """The swarm's aggregator journals every step (aggregator/journal.py snapshot): lmpc and a user's controller,
    resumable or not, give a recordable light state."""
    inputs, scenario = load_data_and_scenario(None, None, 4)
    for name in ("lmpc", f"{user_module}:CheapHeat", f"{user_module}:Resumable"):
        ctl = make_controller(name, "arbitrage", scenario, 0, inputs=inputs, start_row=0)
        loop = LocalLoop(Plant(scenario, inputs, 0), ctl, 1)
        loop.begin_day(0)
        for q in range(3):
            loop.quarter(q)
        state = unpack(*snapshot(loop.agg), STATE_KIND, name)["controller"]
        if name.endswith("CheapHeat"):
            assert state == {}
        elif name.endswith("Resumable"):
            assert state["quarters"] == 3


def test_the_bus_carries_a_user_controllers_name():
    m = decode(encode("aggregator_status", 0.0, state="running", k=3, controller="cheap-heat", fits=0),
               "aggregator_status")
    assert m["controller"] == "cheap-heat"


# ---------------------------------------------------------------------------------------------- runs
def test_a_shipped_class_named_as_a_users_runs_as_the_shipped_one(tmp_path):
    """The wrapper and the constructor convention change nothing: `dhn.aggregator.rule:RuleController` through
    the plugin path gives the daily rows of `--controller rule` in the run's own columns (the plugin run, a
    compared one, also fills the yardstick columns; without the bound, the MPC and lmpc here, to stay light)."""
    rows = {}
    for name in ("rule", "dhn.aggregator.rule:RuleController"):
        out = tmp_path / name.replace(":", "_")
        simulate(RunConfig(controller=name, objective="arbitrage", days=1, start=dt.date(2014, 1, 1), out=out,
                           buildings=4, progress=False, mpc=False, lmpc=False, bound=False))
        rows[name] = json.loads((out / "summary.json").read_text())["daily"]
    own = [k for k, v in rows["rule"][0].items() if v is not None and k != "rule_cost_eur"]
    assert "cost_eur" in own and "comfort_violation_kh" in own
    assert [{k: r[k] for k in own} for r in rows["rule"]] == \
        [{k: r[k] for k in own} for r in rows["dhn.aggregator.rule:RuleController"]]
    compared = rows["dhn.aggregator.rule:RuleController"][0]
    assert compared["baseline_cost_eur"] is not None and compared["rule_cost_eur"] == rows["rule"][0]["cost_eur"]


def test_the_sweep_takes_user_controllers(user_module, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\ndays = 1\nbuildings = 4\n[axes]\ncontroller = ["{user_module}:CheapHeat", "rule"]\n')
    validate(load_spec(spec))
    spec.write_text(f'[sweep]\ndays = 1\nbuildings = 4\n[axes]\ncontroller = ["{user_module}:NoEnd"]\n')
    with pytest.raises(SpecError) as e:
        validate(load_spec(spec))
    assert "[axes] controller" in str(e.value) and "missing methods" in str(e.value)
    assert isinstance(e.value, InputError)


def _dhn(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "mods")}
    return subprocess.run([sys.executable, "-m", "dhn", *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


def test_dhn_simulate_runs_a_user_controller_and_refuses_bad_ones(tmp_path):
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "my_controllers.py").write_text(CONTROLLERS_PY)
    r = _dhn(tmp_path, "simulate", "--controller", "my_controllers:CheapHeat", "--days", "1", "--buildings", "4",
             "--quiet", "--out", "run")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["controller"] == "my_controllers:CheapHeat"
    assert s["arms"] == ["default", "rule", "mpc", "lmpc", "my_controllers:CheapHeat"]     # measured like fqi
    assert set(s["bound_share"]) == set(s["arms"]) and s["information"]["my_controllers:CheapHeat"]["states"] \
        == "measured" and s["information"]["bound"]["forecast"] == "perfect"
    assert len(s["daily"]) == 1 and s["daily"][0]["heat_mwh"] > 0 and s["daily"][0]["tracking_rmse_kw"] is not None
    for name, words in (("my_controllers.CheapHeat", "with a colon"), ("no_such_mod:CheapHeat", "cannot import"),
                        ("my_controllers:NoEnd", "missing methods end_quarter, end_day")):
        r = _dhn(tmp_path, "simulate", "--controller", name, "--days", "1", "--buildings", "4", "--quiet",
                 "--out", "bad")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith("dhn: error: --controller") and name in lines[0] and words in lines[0], lines
        assert not (tmp_path / "bad").exists()


# ---------------------------------------------------------------------------------------------- the swarm
def _swarm_equals_simulate(tmp_path: Path, ctl_class: str) -> None:
    from dhn.bus.session import free_tcp_port
    (tmp_path / "mods").mkdir(exist_ok=True)
    (tmp_path / "mods" / "my_controllers.py").write_text(CONTROLLERS_PY)
    run = ["--controller", f"my_controllers:{ctl_class}", "--days", "1", "--buildings", "4", "--quiet"]
    r = _dhn(tmp_path, "simulate", *run, "--out", "sim")
    assert r.returncode == 0, r.stderr
    r = _dhn(tmp_path, "swarm", *run, "--out", "swarm", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
             "--prefix", f"plug{uuid.uuid4().hex[:8]}", "--timeout", "900")
    assert r.returncode == 0, r.stderr[-3000:]
    sim, sw = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("sim", "swarm"))
    assert sw["mode"] == "swarm" and sw["arms"] == sim["arms"]
    assert len(sw["daily"]) == len(sim["daily"]) == 1
    for a, b in zip(sim["daily"], sw["daily"]):     # as tests/test_swarm.py compares them
        assert a.keys() == b.keys()
        for k, v in a.items():
            if isinstance(v, float):
                assert abs(v - b[k]) <= 1e-9 * max(abs(v), 1e-12), (k, v, b[k])
            else:
                assert v == b[k], (k, v, b[k])


@pytest.mark.slow
@pytest.mark.xdist_group("test_plugins_swarm")
@pytest.mark.parametrize("ctl_class", ["CheapHeat", "Thermostats"])
def test_dhn_swarm_runs_a_user_controller_as_simulate_does(tmp_path, ctl_class):
    """A market controller, and one without a market (the plant learns it from --no-market)."""
    _swarm_equals_simulate(tmp_path, ctl_class)


def test_the_docs_example_names_this_interface():
    doc = (REPO / "docs" / "INTERFACES.md").read_text()
    assert "## Your own controller" in doc
    section = doc.split("## Your own controller", 1)[1].split("\n## ", 1)[0]
    for word in CONTROLLER_METHODS + CONTROLLER_ATTRIBUTES + RESUME_METHODS + ("features", ENTRY_POINT_GROUP):
        assert word in section, word
    assert textwrap.dedent(section).count("```python") >= 1
