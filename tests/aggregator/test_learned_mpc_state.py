"""The learned-model MPC resumes (aggregator/learned_mpc_state.py): its state, recorded at a midnight in the
swarm's journal and put back into a fresh controller, gives the uninterrupted run's setpoints bit for bit; a
damaged state is refused with one line naming the key."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from dhn.aggregator.journal import STATE_KIND, Journal, JournalError, restore, snapshot
from dhn.aggregator.learned_mpc import LearnedMpcController
from dhn.aggregator.learned_mpc_state import LearnedMpcStateError
from dhn.aggregator.logic import AggregatorLogic
from dhn.clock import QUARTERS_PER_DAY
from dhn.engine.inprocess import LocalLoop, max_flow_target_kg_s
from dhn.plant_sim.catalog import load_data_and_scenario
from dhn.plant_sim.plant import Plant
from dhn.records import pack, unpack
from tests.paths import REAL_DATA

pytestmark = pytest.mark.xdist_group("test_learned_mpc_state")   # one worker: the runs are simulated once

DAYS = 4
SAVED_AFTER_DAY = 1
"""The state is recorded at the midnight after this day: the model was fitted twice and carried along a day."""
BUILDINGS = 6
START = dt.date(2014, 1, 6)


def _controller(scenario) -> LearnedMpcController:
    """The run's lmpc (aggregator.factory builds it from the CHP's limit), planning on its model from day 1."""
    return LearnedMpcController(scenario.chp.max_thermal_kw, warmup_days=1)


def _logic(run: dict) -> AggregatorLogic:
    """A fresh AggregatorLogic with a fresh controller, as LocalLoop and the swarm's aggregator node build it."""
    plant = run["plant"]
    return AggregatorLogic(_controller(plant.scenario), plant.inputs, plant.start_row, plant.scenario.chp, 60.0,
                           max_flow_kg_s=max_flow_target_kg_s(plant))


def _days(loop: LocalLoop, days: range, setpoints: list[float]) -> None:
    """Drive the in-process loop (the swarm's AggregatorLogic) through `days`, collecting the setpoints."""
    for d in days:
        loop.begin_day(d)
        for q in range(QUARTERS_PER_DAY):
            setpoints.append(loop.quarter(q)[0])
        loop.end_day(d)


def _plain(v):
    """Objects as their attributes, recursively (to compare whole controllers as recorded values)."""
    if hasattr(v, "__dict__") and not isinstance(v, type):
        return {k: _plain(x) for k, x in vars(v).items()}
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(_plain(x) for x in v)
    return v


def _as_recorded(v) -> str:
    return pack(_plain(v), "compare", inline_max=float("inf"))[0]


def _same_state(a: tuple[str, bytes], b: tuple[str, bytes]) -> bool:
    """Two snapshots hold the same tree (the npz blobs carry the time they were written)."""
    return _as_recorded(unpack(*a, STATE_KIND, "a")) == _as_recorded(unpack(*b, STATE_KIND, "b"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[dict, dict]:
    """The uninterrupted run, and the run stopped at the midnight after SAVED_AFTER_DAY, its logic rebuilt from
    the journal file and continued (what the swarm's aggregator node does on --resume)."""
    if not (REAL_DATA / "weather_2014.csv").is_file():
        pytest.skip(f"real data not found at {REAL_DATA}")
    inputs, scenario = load_data_and_scenario(REAL_DATA, None, BUILDINGS)
    start_row = inputs.row_of(START)
    plant = Plant(scenario, inputs, start_row)
    loop = LocalLoop(plant, _controller(scenario), DAYS)
    straight = {"plant": plant, "setpoints": []}
    _days(loop, range(SAVED_AFTER_DAY + 1), straight["setpoints"])
    straight["state"] = snapshot(loop.agg)
    _days(loop, range(SAVED_AFTER_DAY + 1, DAYS), straight["setpoints"])
    straight.update(controller=loop.agg.controller, chp_kw=loop.recorder.series["chp_kw"])

    plant = Plant(scenario, inputs, start_row)
    loop = LocalLoop(plant, _controller(scenario), DAYS)
    resumed = {"plant": plant, "setpoints": []}
    _days(loop, range(SAVED_AFTER_DAY + 1), resumed["setpoints"])
    path = tmp_path_factory.mktemp("lmpc") / "journal.sqlite"
    journal = Journal(path, {"controller": "lmpc"})
    journal.commit_step(1, SAVED_AFTER_DAY, QUARTERS_PER_DAY - 1, True, snapshot(loop.agg), [])
    journal.close()
    journal = Journal(path, {"controller": "lmpc"}, resume=True)
    resumed["state"] = journal.latest().state
    journal.close()
    resumed["stopped"] = loop.agg.controller
    loop.agg = restore(_logic(resumed), resumed["state"], None, None, where=str(path))   # no transitions, no policy
    resumed["restored"] = _as_recorded(loop.agg.controller)
    _days(loop, range(SAVED_AFTER_DAY + 1, DAYS), resumed["setpoints"])
    resumed.update(controller=loop.agg.controller, chp_kw=loop.recorder.series["chp_kw"])
    return straight, resumed


def test_a_controller_restored_at_midnight_takes_the_uninterrupted_runs_decisions(runs):
    straight, resumed = runs
    assert _same_state(straight["state"], resumed["state"])   # the two runs recorded the same midnight
    after = slice((SAVED_AFTER_DAY + 1) * QUARTERS_PER_DAY, None)
    assert len(straight["setpoints"]) == DAYS * QUARTERS_PER_DAY
    assert resumed["setpoints"] == straight["setpoints"]     # bit for bit, the restored days included
    assert np.array_equal(resumed["chp_kw"][after], straight["chp_kw"][after])
    a, b = straight["controller"], resumed["controller"]
    assert [f["day"] for f in b.fit_log] == list(range(DAYS))   # refitted on the restored measurements, too
    assert b.stats() == a.stats() and len(b.log) == (DAYS - 1) * QUARTERS_PER_DAY
    assert _as_recorded(b) == _as_recorded(a)              # every attribute, the model's and the rule's included


def test_the_restored_controller_holds_every_attribute_of_the_stopped_one(runs):
    """Nothing the controller holds is left out of its state (but the last QuarterInfo, handed anew each quarter)."""
    _, resumed = runs
    old = resumed["stopped"]
    old.info = None
    assert resumed["restored"] == _as_recorded(old)


def _state(runs) -> dict:
    """The controller's state at the recorded midnight, read back from the journal's bytes."""
    return unpack(*runs[1]["state"], STATE_KIND, "test")["controller"]


def _refused(ctl: LearnedMpcController, state: dict, *words: str) -> None:
    before = _as_recorded(ctl)
    with pytest.raises(LearnedMpcStateError) as e:
        ctl.load_state(state)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    assert _as_recorded(ctl) == before                    # nothing was set


def _at(state: dict, path: tuple[str, ...]) -> tuple[dict, str]:
    """The mapping holding the entry at `path` and its key."""
    for k in path[:-1]:
        state = state[k]
    return state, path[-1]


def test_a_quarter_left_open_round_trips(runs):
    """A state recorded between a setpoint and its quarter's end (the swarm journals every dispatch step)."""
    state = _state(runs)
    state["log"]["has_air_c"][-1], state["log"]["air_c"][-1] = False, np.nan
    ctl = _controller(runs[1]["plant"].scenario)
    ctl.load_state(state)
    assert "air_c" not in ctl.log[-1] and "air_c" in ctl.log[-2]
    assert pack(ctl.to_state(), "lmpc", inline_max=float("inf")) == pack(state, "lmpc", inline_max=float("inf"))


@pytest.mark.parametrize("path", [("lmpc_schema",), ("config",), ("measurements",), ("response_model",),
                                  ("warmup",), ("log",), ("day",), ("measurements", "air_c"),
                                  ("response_model", "coef"), ("response_model", "filters"), ("log", "has_air_c"),
                                  ("warmup", "on"), ("config", "band_c"), ("measured", "row")])
def test_a_missing_key_is_refused_with_one_line_naming_it(runs, path):
    state = _state(runs)
    parent, key = _at(state, path)
    del parent[key]
    _refused(_controller(runs[1]["plant"].scenario), state, repr(".".join(path)), "missing")


def test_a_corrupted_state_is_refused_with_one_line_naming_the_key(runs):
    ctl = _controller(runs[1]["plant"].scenario)
    corrupt = [(("lmpc_schema",), 99, "this version reads"), (("measurements", "air_c"), np.zeros(3), "shape"),
               (("measurements", "solar_w_m2"), "x", "shape"), (("response_model", "coef"), np.zeros(2), "shape"),
               (("response_model", "k"), 1.5, "int"), (("day",), True, "int"), (("log", "row"), [1, 2], "shape"),
               (("warmup", "surprise"), 1, "not an attribute"), (("config", "band_c"), (18.0, 22.0), "built with"),
               (("measured", "solar_w_m2"), np.zeros(3), "shape"), (("fit_log",), {}, "list")]
    for path, value, word in corrupt:
        state = _state(runs)
        parent, key = _at(state, path)
        parent[key] = value
        _refused(ctl, state, repr(".".join(path)), word)
    _refused(ctl, [], "mapping")


def test_the_journal_refuses_a_damaged_lmpc_state_with_one_line(runs):
    """Through the swarm's resume path (aggregator.journal.restore): a JournalError naming the file and the key."""
    tree = unpack(*runs[1]["state"], STATE_KIND, "test")
    del tree["controller"]["measurements"]["rows"]
    with pytest.raises(JournalError) as e:
        restore(_logic(runs[1]), pack(tree, STATE_KIND), None, None, where="run/journal.sqlite")
    msg = str(e.value)
    assert "\n" not in msg and "run/journal.sqlite" in msg and "'measurements.rows'" in msg, msg
