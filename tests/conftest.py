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
