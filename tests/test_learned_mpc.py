"""The model-based learner: the ARX model of the mean air temperature (aggregator/arx.py) and the MPC
on it (aggregator/learned_mpc.py)."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from dhn.aggregator.arx import ArxModel, Weather, filtered
from dhn.aggregator.costs import quarter_cost_eur, thermal_price_eur_mwh
from dhn.aggregator.learned_mpc import LearnedMpcController
from dhn.aggregator.rule import RuleController
from dhn.launch.inprocess import run_arm
from dhn.launch.simulate import RunConfig, prepare
from dhn.plant_sim.plant import Plant


def synthetic(n=3000, seed=0, lags=(2, 2), tau_h=(6.0,)):
    """Data from an ARX system of the model's own structure, with known coefficients and no noise."""
    rng = np.random.default_rng(seed)
    na, nb = lags
    truth = ArxModel(na, nb, tau_h=tau_h)
    hour = (np.arange(n) // 4) % 24
    w = Weather(5 + 3 * np.sin(np.arange(n) / 200.0), rng.uniform(0, 200, (n, 4)), rng.uniform(0, 8, n))
    p = rng.uniform(0, 1000, n)
    # stable: air lags sum to 0.9; 1 MWh-quarter raises the air ~0.1 K in the long run
    coef = np.r_[[0.7, 0.2][:na], [6e-5, 3e-5][:nb], [1e-5] * len(tau_h), 0.02, [1e-4, 2e-4, 3e-4, 1e-4],
                 -0.001, 1.6 + 0.05 * np.sin(np.arange(24) / 4.0)]
    truth.coef_ = coef
    f = filtered(p, truth.alphas)
    y = np.empty(n + 1)
    y[:max(na, nb)] = 20.0
    for k in range(max(na, nb) - 1, n):
        ys = y[k - np.arange(na)]
        ps = p[k - np.arange(nb)]
        j = na + nb + len(tau_h)   # first weather coefficient
        y[k + 1] = (coef[:na] @ ys + coef[na:na + nb] @ ps + coef[na + nb:j] @ f[k] + coef[j] * w.outdoor_c[k]
                    + coef[j + 1:j + 5] @ w.solar_w_m2[k] + coef[j + 5] * w.wind_m_s[k] * (y[k] - w.outdoor_c[k])
                    + coef[-24:][hour[k]])
    return truth, y, p, w, hour, f


def test_fit_recovers_a_known_arx_system():
    truth, y, p, w, hour, _ = synthetic()
    m = ArxModel(2, 2, ridge=0.0, tau_h=(6.0,)).fit(y, p, w, hour)
    np.testing.assert_allclose(m.coef_, truth.coef_, rtol=1e-5, atol=1e-8)
    assert m.rmse_c_ < 1e-8


def test_affine_prediction_equals_simulating_the_powers():
    truth, y, p, w, hour, f = synthetic()
    k, n = 2000, 96
    free, gain = truth.predict_affine(y[k - 1:k + 1], p[k - 1:k], f[k - 1],
                                      Weather(w.outdoor_c[k:k + n], w.solar_w_m2[k:k + n], w.wind_m_s[k:k + n]),
                                      hour[k:k + n])
    np.testing.assert_allclose(free + gain @ p[k:k + n], y[k + 1:k + n + 1], atol=1e-9)
    # causal: a power never acts on an earlier temperature
    assert np.allclose(np.triu(gain, 1), 0.0)
    assert gain[0, 0] == pytest.approx(truth.coef_[2] + truth.coef_[4] * truth.alphas[0])


def test_fit_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="air_c needs"):
        ArxModel().fit(np.zeros(10), np.zeros(10), Weather(np.zeros(10), np.zeros((10, 4)), np.zeros(10)),
                       np.zeros(10, int))


def test_learned_mpc_beats_its_warmup_rule_and_keeps_the_mean_in_band():
    """Four days: two of the rule (warm-up), then two of MPC on the model fitted on the days before."""
    cfg = RunConfig("fqi", "arbitrage", 4, dt.date(2014, 1, 1), out=None)
    inputs, scenario, start_row = prepare(cfg)
    lam = thermal_price_eur_mwh(inputs.price_eur_mwh, scenario.chp.gas_eur_mwh, scenario.chp.eta, scenario.chp.phi)
    ctl = LearnedMpcController.for_inputs(inputs, start_row, scenario.chp.max_thermal_kw, lam, warmup_days=2)
    arm = run_arm(Plant(scenario, inputs, start_row), ctl, 4)
    assert [f["day"] for f in ctl.fit_log] == [1, 2, 3]
    assert ctl.fit_log[-1]["one_step_rmse_c"] < 0.1    # measured 0.036 K
    learned = slice(192, 384)
    assert len(ctl.log) == 192                        # one plan per quarter once the model exists
    horizons = [r["horizon"] for r in ctl.log[:96]]
    assert horizons[0] == 96 and horizons[51] == 45 and horizons[52] == 140   # prices known from 13:00
    mean_air = arm.mean_air_c[learned]
    assert mean_air.min() > 19.3 and mean_air.max() < 20.7, (mean_air.min(), mean_air.max())
    st = ctl.stats()
    assert st["one_step_air_error_rmse_c"] < 0.1        # measured 0.034 K
    assert arm.violation_kh[learned].sum() / 2 / scenario.n_buildings < 0.3   # measured 0.13 K h per building-day
    # cheaper than the rule it started from, over the same two days, at better comfort
    rule = run_arm(Plant(scenario, inputs, start_row), RuleController(scenario.chp.max_thermal_kw), 4)
    lam_days = lam[start_row + 192:start_row + 384]
    cost, rule_cost = (quarter_cost_eur(a.chp_kw[learned], lam_days).sum() for a in (arm, rule))
    assert cost < 0.97 * rule_cost, (cost, rule_cost)                            # measured 1402 vs 1478 EUR
    assert arm.violation_kh[learned].sum() < rule.violation_kh[learned].sum()    # measured 25.5 vs 60.5 K h
