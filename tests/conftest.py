"""Shared test fixtures: where the real Belgian data lives (beside the checkout), small input series."""
from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "data" / "belgium-2014"


@pytest.fixture
def real_data() -> Path:
    if not (REAL_DATA / "weather_2014.csv").exists():
        pytest.skip("shared/data/belgium-2014 is not beside the checkout")
    return REAL_DATA


def constant_inputs(days: int, outdoor_c: float, wind_m_s: float = 4.0, ground_c: float = 10.0,
                    solar: float = 0.0, price: float = 40.0):
    """An InputSeries with constant weather and price."""
    from dhn.plant_sim.data import InputSeries
    n = days * 96
    return InputSeries(start=dt.date(2014, 1, 1), outdoor_c=np.full(n, outdoor_c), ground_c=np.full(n, ground_c),
                       solar_w_m2=np.full((n, 4), solar), wind_m_s=np.full(n, wind_m_s),
                       price_eur_mwh=np.full(n, price), source="constant test inputs")


# Modules whose tests start swarms of OS processes, zenoh routers, browsers or a Ray cluster, or share one
# learner run (test_report): each takes tens of seconds. They are `slow`, so `pytest -m "not slow"` is the
# quick loop; CI runs everything.
PROCESS_MODULES = {"test_swarm", "test_faults", "test_persistence", "test_concentrator_swarm", "test_access",
                   "test_web", "test_sweep", "test_readme", "test_fuzz", "test_report"}
# single tests over about 10 s elsewhere
SLOW_TESTS = {"test_fqi_run_is_deterministic_and_follows_the_contract", "test_report_renders_expected_figures",
              "test_bus_subscriber_with_zenoh_and_msgpack_only_sees_every_key", "test_simulate_runs_the_mpc_arm",
              "test_peak_run_records_one_tuple_per_day",
              "test_baseline_recovers_policy_under_action_independent_noise", "test_policy_fit_prints_one_json_line"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        if module in PROCESS_MODULES or item.originalname in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
        if module in PROCESS_MODULES:
            # pytest-xdist (`--dist loadgroup`, pyproject's addopts): one module's swarms run one after another on
            # one worker, and its module-scoped fixtures are built once
            item.add_marker(pytest.mark.xdist_group(module))
