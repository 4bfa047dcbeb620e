"""The peak bound's column generation against the one coupled LP over all buildings (drivers.peak_bound_exact_kw)."""
import datetime as dt

import numpy as np
import pytest

from dhn.aggregator import bound as B

BAND = (19.5, 20.5)
LOSS_KW = np.full(96, 5.0)


@pytest.fixture(scope="module")
def small_plant():
    """4 buildings on their first day of 6 January 2014 (the bundled data), as test_bound builds them."""
    from dhn.plant_sim.catalog import load_data_and_scenario
    from dhn.plant_sim.plant import Plant
    inputs, sc = load_data_and_scenario(None, None, 4)
    row = inputs.row_of(dt.date(2014, 1, 6))
    plant = Plant(sc, inputs, row, seed=3)
    return plant, inputs, sc, row


def _day(small_plant, x0: np.ndarray):
    """The DayLps from states x0, each building ending with at least the plant's start stored heat; the coupled
    LP's peak with that end condition."""
    plant, inputs, sc, row = small_plant
    n = plant.b.n
    x_start = np.stack([plant.air_c, plant.envelope_c, plant.heating_c]).astype(float)
    ws = [B.stored_heat_weights(plant.b, i) for i in range(n)]
    e_min = np.array([float(ws[i] @ x_start[:, i]) for i in range(n)])
    lps = [B.condense(B.quarter_models(plant.b, i, inputs, row, 96, plant.dt_s, sc.chp.supply_temp_c,
                                       gains=plant.gains), 0, 96, x0[:, i]) for i in range(n)]
    exact, _, _ = B.peak_bound_exact_kw(plant.b, inputs, row, x0, BAND, LOSS_KW, sc.chp.max_thermal_kw, plant.dt_s,
                                        sc.chp.supply_temp_c, end_weights_min=(np.stack(ws, axis=1), e_min),
                                        gains=plant.gains)
    return lps, [(w, e) for w, e in zip(ws, e_min)], exact


def test_column_generation_has_the_coupled_lps_peak_within_its_gap(small_plant):
    plant = small_plant[0]
    lps, end, exact = _day(small_plant, np.stack([plant.air_c, plant.envelope_c, plant.heating_c]).astype(float))
    res = B.peak_day(lps, BAND, LOSS_KW, end)
    assert res.gap_kw <= B.PEAK_TOL_KW and res.strict_buildings == 0
    assert res.lower_kw <= exact + 1e-6 <= res.value_kw + 2e-6
    assert abs(res.value_kw - exact) <= res.gap_kw + 1e-6
    assert res.value_kw == pytest.approx(float(np.max(res.heat_kw + LOSS_KW)))   # the peak of the master's plan
    # the 3 subgradient steps the yardstick took before stay well below the plant's limit on this day
    old, _ = B.peak_bound_kw(lps, BAND, LOSS_KW, end, iterations=3)
    assert old < exact - res.gap_kw - 1.0
    tight = B.peak_day(lps, BAND, LOSS_KW, end, tol_kw=1e-3)
    assert tight.gap_kw <= 1e-3 and tight.value_kw == pytest.approx(exact, abs=2e-3)


def test_a_building_that_cannot_hold_the_band_is_priced_at_the_strict_comfort_price(small_plant):
    """A building starting at 18 C cannot be in the band by the day's first checked instant: its K h are priced
    as the coupled LP prices them, and the peak is still the coupled LP's."""
    plant = small_plant[0]
    x0 = np.stack([plant.air_c, plant.envelope_c, plant.heating_c]).astype(float)
    x0[0, 0], x0[1, 0] = 18.0, 17.0
    lps, end, exact = _day(small_plant, x0)
    res = B.peak_day(lps, BAND, LOSS_KW, end)
    assert res.strict_buildings == 1 and res.gap_kw <= B.PEAK_TOL_KW
    assert res.lower_kw <= exact + 1e-6 <= res.value_kw + 2e-6
