"""`--controller fqi-paper`: its settings are the table of docs/FQI.md, and it runs and repeats as a shipped learner."""
from __future__ import annotations

import ast
import datetime as dt
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dhn.aggregator.choices import CONTROLLER_NAMES, FQI_CONTROLLERS, FQI_PAPER, peak_policy_of
from dhn.aggregator.controllers import DayContext, FqiArbitrage, FqiPeak
from dhn.aggregator.factory import make_controller
from dhn.aggregator.fqi_paper import PAPER_FEATURES, FqiPaperArbitrage, FqiPaperPeak
from dhn.aggregator.interface import Controller
from dhn.aggregator.plugins import check_controller, resumable
from dhn.aggregator.state import PEAK_FEATURES
from dhn.clock import QUARTERS_PER_DAY
from dhn.engine.config import RunConfig, compared
from dhn.engine.simulate import simulate
from dhn.plant_sim.catalog import load_data_and_scenario
from tests.paths import REAL_DATA, REPO

FQI_DOC = REPO / "docs" / "FQI.md"
SECTION = "## The paper's configuration: fqi-paper"
P_MAX_KW = 1100.0
RUN = ["--controller", FQI_PAPER, "--days", "2", "--buildings", "4", "--seed", "3", "--no-bound"]
pytestmark = pytest.mark.xdist_group("test_fqi_paper")   # one worker builds the run folder once


def documented(table: str) -> dict:
    """The `name=value` settings of the fqi-paper column of docs/FQI.md's table under `### {table}`."""
    part = FQI_DOC.read_text().split(SECTION, 1)[1].split(f"### {table}", 1)[1].split("\n#", 1)[0]
    rows = [line for line in part.splitlines() if line.startswith("| ") and not line.startswith("| Setting")]
    settings: dict = {}
    for row in rows:
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        assert len(cells) == 4, row
        for key, value in re.findall(r"`(\w+)=([^`]+)`", cells[2]):
            assert key not in settings, key
            settings[key] = ast.literal_eval(value)
    return settings


def day_context(day: int) -> DayContext:
    lam = 40.0 + 20.0 * np.sin(np.linspace(0.0, 2.0 * np.pi, QUARTERS_PER_DAY))
    return DayContext(day=day, lam_eur_mwh=lam, outdoor_c=np.full(QUARTERS_PER_DAY, 5.0), p_max_kw=P_MAX_KW)


def fitted_arbitrage(ctl: FqiArbitrage) -> FqiArbitrage:
    """`ctl` after one day of synthetic quarter-hours through the controller interface and the next morning's fit."""
    rng = np.random.default_rng(0)
    ctl.begin_day(day_context(0), np.array([20.0, 5.0]))
    k = len(ctl.features)
    x = np.r_[0.0, 20.0 + rng.normal(0.0, 0.3, k - 1)]
    for q in range(QUARTERS_PER_DAY):
        u = ctl.setpoint_kw(q, x)
        x_next = np.r_[float((q + 1) % QUARTERS_PER_DAY), x[1:] + rng.normal(0.0, 0.05, k - 1)]
        ctl.end_quarter(q, x, u, 0.9 * u, x_next)
        x = x_next
    ctl.begin_day(day_context(1), np.array([20.0, 5.0]))
    assert ctl.model is not None
    return ctl


def fitted_peak(ctl: FqiPeak, days: int = 9) -> FqiPeak:
    """`ctl` after `days` synthetic days (initial air, expected outdoor; the day's peak) and the next morning's fit."""
    rng = np.random.default_rng(1)
    for d in range(days + 1):
        x_day = np.array([20.0 + rng.normal(0.0, 0.2), rng.uniform(-5.0, 12.0)])
        ctl.begin_day(day_context(d), x_day)
        if d < days:
            ctl.end_day(ctl.setpoint_kw(0, np.zeros(4)) + rng.uniform(0.0, 100.0), x_day)
    assert ctl.model is not None
    return ctl


def estimator_settings(ctl, features: tuple[str, ...]) -> dict:
    """What the table lists of a fitted learner: its estimator's parameters and the controller's own settings."""
    params = {k: v for k, v in ctl.model.get_params().items() if k not in ("actions", "random_state", "cost_rate")}
    return {**params, "features": tuple(features), "n_actions": len(ctl.actions), "tau0": ctl.tau0}


def test_the_arbitrage_settings_are_the_documented_table():
    ctl = fitted_arbitrage(FqiPaperArbitrage(P_MAX_KW, 0))
    table = documented("Arbitrage")
    have = {**estimator_settings(ctl, ctl.features), "known_cost": ctl.known_cost}
    assert {k: have[k] for k in table} == table
    assert table["features"] == PAPER_FEATURES == tuple(ctl.tuples.feature_names)
    assert ctl.model.cost_rate is None and ctl.model.measure_estimator_ is None   # Algorithm 1: no known term
    assert ctl.model.n_iterations_ == QUARTERS_PER_DAY
    # the settings the paper does not state are today's fqi's
    fqi = fitted_arbitrage(FqiArbitrage(P_MAX_KW, 0))
    today = estimator_settings(fqi, fqi.features)
    for key in ("n_actions", "tau0", "n_estimators", "min_samples_leaf", "max_features", "horizon", "gamma"):
        assert have[key] == today[key], key


def test_the_peak_settings_are_the_documented_table_and_fqi_daily():
    ctl = fitted_peak(FqiPaperPeak(P_MAX_KW, 0))
    table = documented("Peak shaving")
    have = {**estimator_settings(ctl, ctl.tuples.feature_names), "random_days": ctl.random_days}
    assert {k: have[k] for k in table} == table
    assert table["features"] == PEAK_FEATURES
    daily = fitted_peak(FqiPeak(P_MAX_KW, 0))   # `fqi --peak-policy daily`: the same learner, another name
    mine, theirs = (c.model.get_params() for c in (ctl, daily))
    assert np.array_equal(mine.pop("actions"), theirs.pop("actions")) and mine == theirs
    assert [ctl.u, *ctl.tuples.c] == [daily.u, *daily.tuples.c]


def test_fqi_paper_is_a_shipped_compared_learner():
    assert FQI_PAPER in CONTROLLER_NAMES and FQI_PAPER in FQI_CONTROLLERS and compared(FQI_PAPER)
    check_controller(FQI_PAPER, "peak")
    assert resumable(FQI_PAPER)
    scenario = load_data_and_scenario(None, None, 4)[1]
    arbitrage = make_controller(FQI_PAPER, "arbitrage", scenario, 0)
    assert isinstance(arbitrage, FqiPaperArbitrage) and isinstance(arbitrage, Controller)
    for policy in ("daily", "quarter", None):   # the paper's peak learner decides once a day, whatever the option
        assert isinstance(make_controller(FQI_PAPER, "peak", scenario, 0, policy), FqiPaperPeak)
        assert peak_policy_of(FQI_PAPER, policy) == "daily"
    assert peak_policy_of("fqi", "quarter") == "quarter"
    assert arbitrage.name == FqiPaperPeak.name == FQI_PAPER
    assert make_controller("fqi", "arbitrage", scenario, 0).name == "fqi"


def data_args() -> list[str]:
    return ["--data", str(REAL_DATA)] if (REAL_DATA / "weather_2014.csv").exists() else []


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A two-day, four-building `dhn simulate --controller fqi-paper` run folder (every yardstick arm, no bound)."""
    out = tmp_path_factory.mktemp("fqi_paper") / "run"
    r = subprocess.run([sys.executable, "-m", "dhn", "simulate", *RUN, *data_args(), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_a_run_writes_the_arm_and_its_tuples(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["controller"] == FQI_PAPER and summary["arms"][0] == "default"
    assert summary["arms"][-1] == FQI_PAPER and "fqi" not in summary["arms"]
    assert [f["iterations"] for f in summary["fit_log"]] == [QUARTERS_PER_DAY]   # day 1's fit, Algorithm 1
    with np.load(run_dir / "tuples.npz") as t:
        assert tuple(str(s) for s in t["feature_names"]) == PAPER_FEATURES
        assert t["x"].shape == (2 * QUARTERS_PER_DAY, len(PAPER_FEATURES))
    with np.load(run_dir / "timeseries.npz") as ts:
        assert f"{FQI_PAPER}__chp_kw" in ts.files


@pytest.mark.slow
def test_the_same_seed_gives_the_same_daily_rows(run_dir, tmp_path):
    data = data_args()
    cfg = RunConfig(controller=FQI_PAPER, objective="arbitrage", days=2, start=dt.date(2014, 1, 1),
                    out=tmp_path / "again", buildings=4, seed=3, data=Path(data[1]) if data else None,
                    progress=False, bound=False)
    simulate(cfg)
    first, again = (json.loads((d / "summary.json").read_text()) for d in (run_dir, tmp_path / "again"))
    assert (again["start"], again["seed"], again["arms"]) == (first["start"], first["seed"], first["arms"])
    assert again["daily"] == first["daily"]
    assert (tmp_path / "again" / "daily.csv").read_bytes() == (run_dir / "daily.csv").read_bytes()
