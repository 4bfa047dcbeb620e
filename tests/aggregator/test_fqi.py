"""Tests for aggregator.fqi (fitted Q-iteration) and aggregator.exploration."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from dhn.aggregator.exploration import (
    absolute_temperature,
    boltzmann_probabilities,
    harmonic_temperature,
    q_spread,
)
from dhn.aggregator.fqi import FittedQIteration

# --------------------------------------------------------------------------
# A tiny deterministic finite-horizon storage MDP, solved exactly by DP.
# state (t, soc), actions {0, 1} (charge one unit or not), price cheap at
# night and expensive in the day, penalty if soc < target after the last step.
H = 12
S_MAX = 6
TARGET = 4
PENALTY = 20.0
PRICE = np.array([1, 1, 2, 1, 3, 5, 5, 4, 6, 2, 5, 6], dtype=float)


def toy_step(t, s, u):
    s2 = min(s + u, S_MAX)
    c = u * PRICE[t]
    if t == H - 1:
        c += PENALTY * max(0, TARGET - s2)
    return s2, c


def toy_dp():
    V = np.zeros((H + 1, S_MAX + 1))
    for t in range(H - 1, -1, -1):
        for s in range(S_MAX + 1):
            V[t, s] = min(c + V[t + 1, s2] for s2, c in (toy_step(t, s, u) for u in (0, 1)))
    return V


def toy_data(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    X, U, C, XN = [], [], [], []
    for _ in range(n):
        t, s, u = int(rng.integers(0, H)), int(rng.integers(0, S_MAX + 1)), int(rng.integers(0, 2))
        s2, c = toy_step(t, s, u)
        X.append([t, s])
        U.append(u)
        C.append(c)
        XN.append([t + 1, s2])
    return np.array(X, float), np.array(U, float), np.array(C), np.array(XN, float)


def rollout(model, t0, s0):
    s, total = s0, 0.0
    for t in range(t0, H):
        u = int(model.greedy(np.array([[t, s]], float))[0])
        s, c = toy_step(t, s, u)
        total += c
    return total


def toy_model(strategy, **kw):
    params = dict(actions=[0, 1], n_estimators=20, horizon=H, time_feature=0, strategy=strategy,
                  n_iterations=H, random_state=0)
    params.update(kw)
    return FittedQIteration(**params)


@pytest.fixture(scope="module")
def toy_fits():
    X, U, C, XN = toy_data()
    return {s: toy_model(s).fit(X, U, C, XN) for s in ("full", "backward")}


@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_toy_mdp_reaches_dp_optimum(toy_fits, strategy):
    V = toy_dp()
    m = toy_fits[strategy]
    # held-out start states: episodes are evaluated from states, not replayed tuples
    starts = [(0, s) for s in range(S_MAX + 1)] + [(3, 0), (5, 2), (7, 1), (9, 3), (10, 0)]
    regret = [rollout(m, t0, s0) - V[t0, s0] for t0, s0 in starts]
    assert max(regret) <= 1e-6 + 0.5, regret
    assert np.mean(regret) <= 0.1


@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_toy_q_values_close_to_dp(toy_fits, strategy):
    V = toy_dp()
    m = toy_fits[strategy]
    states = np.array([[t, s] for t in range(H) for s in range(S_MAX + 1)], float)
    q = m.q_values(states)
    assert q.shape == (states.shape[0], 2)
    q_true = np.array(
        [[c + V[t + 1, s2] for s2, c in (toy_step(t, s, u) for u in (0, 1))]
         for t in range(H) for s in range(S_MAX + 1)]
    )
    assert np.max(np.abs(q.min(axis=1) - q_true.min(axis=1))) < 2.0


def test_fit_attributes_and_sklearn_style(toy_fits):
    m = toy_fits["backward"]
    assert m.n_samples_ == 1500
    assert m.n_iterations_ == H + m.n_refine  # one sweep step per time slice + refinement
    assert toy_fits["full"].n_iterations_ == H
    assert m.fit_time_s_ > 0
    assert m.q_spread_ > 0
    np.testing.assert_array_equal(m.actions_, [0.0, 1.0])
    params = m.get_params()
    assert params["strategy"] == "backward" and params["actions"] == [0, 1]
    c = clone(m)
    assert not hasattr(c, "estimator_")
    X, U, C, XN = toy_data(200, seed=3)
    assert c.fit(X, U, C, XN) is c


def test_not_fitted():
    with pytest.raises(NotFittedError):
        FittedQIteration().q_values(np.zeros((1, 2)))


def _toy_q(strategy, **kw):
    """Q on every (t, soc) of a 10-tree toy_model(strategy, **kw) fitted to 600 toy transitions (seed 1)."""
    X, U, C, XN = toy_data(600, seed=1)
    grid = np.array([[t, s] for t in range(H) for s in range(S_MAX + 1)], float)
    return toy_model(strategy, n_estimators=10, **kw).fit(X, U, C, XN).q_values(grid)


@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_deterministic_for_fixed_random_state(strategy):
    q1 = _toy_q(strategy, random_state=7)
    np.testing.assert_array_equal(q1, _toy_q(strategy, random_state=7))
    assert not np.array_equal(q1, _toy_q(strategy, random_state=8))


@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_n_jobs_does_not_change_result(strategy):
    np.testing.assert_array_equal(_toy_q(strategy, n_jobs=1), _toy_q(strategy, n_jobs=2))


# ------------------------------------------------------------------ baseline
def _toy_with_weather(n, seed, scale):
    """The toy MDP plus a 'weather' feature w in [0, 1] that costs scale * w every step, whatever the action."""
    X, U, C, XN = toy_data(n, seed)
    w = np.random.default_rng(seed + 100).uniform(0.0, 1.0, n)
    return np.column_stack([X, w]), U, C + scale * w, np.column_stack([XN, w])


def _regret_with_weather(model, w):
    V = toy_dp()
    starts = [(0, s) for s in range(S_MAX + 1)] + [(3, 0), (5, 2), (7, 1), (9, 3), (10, 0)]
    out = []
    for t0, s0 in starts:
        s, total = s0, 0.0
        for t in range(t0, H):
            u = int(model.greedy(np.array([[t, s, w]], float))[0])
            s, c = toy_step(t, s, u)
            total += c
        out.append(total - V[t0, s0])
    return out


def test_baseline_is_state_only_part_of_q():
    X, U, C, XN = _toy_with_weather(600, 0, 20.0)
    m = toy_model("backward", n_estimators=10, baseline_leaf=10).fit(X, U, C, XN)
    grid = X[:50]
    q = m.q_values(grid)
    Z = np.column_stack([np.repeat(grid, 2, axis=0), np.tile([0.0, 1.0], 50)])
    v = m.estimator_.base.predict(grid)
    np.testing.assert_allclose(q, v[:, None] + m.estimator_.residual.predict(Z).reshape(50, 2))
    assert m.estimator_.base.n_features_in_ == X.shape[1]   # V never sees the action
    np.testing.assert_array_equal(q, toy_model("backward", n_estimators=10, baseline_leaf=10)
                                  .fit(X, U, C, XN).q_values(grid))


@pytest.mark.slow
def test_baseline_recovers_policy_under_action_independent_noise():
    # a cost offset that depends on the weather only changes no decision; one ensemble on [x, u]
    # spends its splits on it, the baseline takes it out first (mean regret over 5 data sets;
    # measured 2.89 without, 1.71 with)
    plain, based = [], []
    for seed in range(5):
        X, U, C, XN = _toy_with_weather(1500, seed, 20.0)
        for bl, out in ((None, plain), (10, based)):
            m = toy_model("backward", baseline_leaf=bl, random_state=seed).fit(X, U, C, XN)
            out += [r for w in (0.1, 0.5, 0.9) for r in _regret_with_weather(m, w)]
    assert np.mean(based) < 0.8 * np.mean(plain), (np.mean(based), np.mean(plain))


# ------------------------------------------------------------------ Boltzmann
def test_boltzmann_limits(toy_fits):
    m = toy_fits["full"]
    X = np.array([[t, s] for t in range(H) for s in range(S_MAX + 1)], float)
    g = m.greedy(X)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(m.boltzmann(X, 0.0, rng), g)
    np.testing.assert_array_equal(m.boltzmann(X, -1.0, rng), g)
    # tau -> 0: greedy wherever the minimiser is unique (exact ties stay shared)
    q = m.q_values(X)
    unique = np.abs(q[:, 0] - q[:, 1]) > 1e-6
    assert unique.sum() > 20
    np.testing.assert_array_equal(m.boltzmann(X[unique], 1e-9, rng), g[unique])
    # huge temperature: uniform over the two actions
    x = np.repeat(X[5:6], 20000, axis=0)
    draws = m.boltzmann(x, 1e9, np.random.default_rng(1))
    assert abs(np.mean(draws == 1.0) - 0.5) < 0.02
    # seeds and RandomState are accepted and reproducible
    np.testing.assert_array_equal(m.boltzmann(X, 5.0, 3), m.boltzmann(X, 5.0, 3))
    m.boltzmann(X, 5.0, np.random.RandomState(0))


def test_boltzmann_probabilities_formula():
    q = np.array([[1.0, 2.0, 4.0], [0.0, 0.0, 0.0]])
    p = boltzmann_probabilities(q, 1.0)
    expected = np.exp(-np.array([0.0, 1.0, 3.0]))
    np.testing.assert_allclose(p[0], expected / expected.sum())
    np.testing.assert_allclose(p[1], 1 / 3)
    np.testing.assert_array_equal(boltzmann_probabilities(q, 0.0)[0], [1, 0, 0])
    np.testing.assert_allclose(boltzmann_probabilities(q, np.inf), 1 / 3)
    # numerically stable for large Q
    assert np.all(np.isfinite(boltzmann_probabilities(q * 1e6, 1e-3)))


def test_boltzmann_frequencies_match_probabilities():
    # single state, costs that differ by action: empirical frequencies follow the soft-min
    X = np.zeros((60, 1))
    U = np.tile([0.0, 1.0, 2.0], 20)
    C = np.array([0.0, 1.0, 2.0])[np.tile([0, 1, 2], 20)]
    m = FittedQIteration(n_estimators=5, n_iterations=1, strategy="full", random_state=0)
    m.fit(X, U, C, X, terminal=np.ones(60, bool))
    np.testing.assert_allclose(m.q_values(X[:1]), [[0.0, 1.0, 2.0]])
    draws = m.boltzmann(np.zeros((30000, 1)), 1.0, np.random.default_rng(0))
    freq = np.array([np.mean(draws == a) for a in (0.0, 1.0, 2.0)])
    p = np.exp(-np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(freq, p / p.sum(), atol=0.015)


def test_greedy_tie_break_lowest_index():
    X = np.zeros((40, 1))
    U = np.tile([5.0, 1.0, 3.0, 7.0], 10)
    C = np.zeros(40)
    m = FittedQIteration(actions=[5.0, 1.0, 3.0, 7.0], n_estimators=5, n_iterations=3, strategy="full",
                         random_state=0).fit(X, U, C, X)
    np.testing.assert_array_equal(m.greedy(np.zeros((3, 1))), [5.0, 5.0, 5.0])
    # actions=None: sorted distinct values of U
    m2 = FittedQIteration(n_estimators=5, n_iterations=2, strategy="full", random_state=0).fit(X, U, C, X)
    np.testing.assert_array_equal(m2.actions_, [1.0, 3.0, 5.0, 7.0])
    np.testing.assert_array_equal(m2.greedy(np.zeros((1, 1))), [1.0])


# ------------------------------------------------------------------ terminal
def _two_state_data():
    # state A = [0] -> B = [1] with cost 1; B -> B with cost 100 (never terminal)
    X = np.array([[0.0]] * 10 + [[1.0]] * 10)
    XN = np.array([[1.0]] * 20)
    U = np.zeros(20)
    C = np.array([1.0] * 10 + [100.0] * 10)
    return X, U, C, XN


def test_terminal_transitions_not_bootstrapped():
    X, U, C, XN = _two_state_data()
    term = np.array([True] * 10 + [False] * 10)
    m = FittedQIteration(n_estimators=5, n_iterations=3, strategy="full", random_state=0)
    q = m.fit(X, U, C, XN, terminal=term).q_values(np.array([[0.0], [1.0]]))
    np.testing.assert_allclose(q[:, 0], [1.0, 300.0])
    q_nt = m.fit(X, U, C, XN).q_values(np.array([[0.0], [1.0]]))
    np.testing.assert_allclose(q_nt[:, 0], [201.0, 300.0])


def test_gamma_discounts_bootstrap():
    X, U, C, XN = _two_state_data()
    m = FittedQIteration(n_estimators=5, n_iterations=2, strategy="full", random_state=0, gamma=0.5)
    q = m.fit(X, U, C, XN).q_values(np.array([[0.0], [1.0]]))
    np.testing.assert_allclose(q[:, 0], [1.0 + 0.5 * 100.0, 150.0])


@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_terminal_mid_episode_and_default_end_of_horizon(strategy):
    # time feature column 0, horizon 4; a second feature z: z = 1 means the
    # episode ends after this step (explicit terminal) at t = 1.
    rows, us, cs, nxt, term = [], [], [], [], []
    for _rep in range(4):
        for t in range(4):
            for z in (0.0, 1.0):
                for u in (0.0, 1.0):
                    rows.append([t, z])
                    us.append(u)
                    cs.append(1.0 + u)
                    nxt.append([t + 1, z])
                    term.append(t == 3 or (z == 1.0 and t == 1))
    X, U, C, XN, T = map(np.asarray, (rows, us, cs, nxt, term))
    keep = ~((X[:, 1] == 1.0) & (X[:, 0] > 1))  # no data after the early end
    m = FittedQIteration(n_estimators=10, n_iterations=4, horizon=4, time_feature=0, strategy=strategy,
                         random_state=0)
    m.fit(X[keep], U[keep], C[keep], XN[keep], terminal=T[keep])
    q = m.q_values(np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 0.0]]))
    np.testing.assert_allclose(q[:, 0], [4.0, 1.0, 1.0], atol=1e-9)
    # terminal=None: the last time step (horizon - 1) ends the episode
    keep0 = X[:, 1] == 0.0
    m.fit(X[keep0], U[keep0], C[keep0], XN[keep0])
    np.testing.assert_allclose(m.q_values(np.array([[0.0, 0.0]]))[:, 0], [4.0], atol=1e-9)


def test_backward_infers_horizon_and_terminal():
    X, U, C, XN = toy_data(800, seed=2)
    grid = np.array([[t, s] for t in range(H) for s in range(S_MAX + 1)], float)
    a = toy_model("backward", n_estimators=10).fit(X, U, C, XN).q_values(grid)
    b = toy_model("backward", n_estimators=10, horizon=None).fit(X, U, C, XN).q_values(grid)
    np.testing.assert_array_equal(a, b)


def test_full_tol_stops_early():
    X = np.zeros((20, 1))
    U = np.zeros(20)
    C = np.ones(20)
    m = FittedQIteration(n_estimators=3, n_iterations=50, strategy="full", tol=1e-9, random_state=0)
    m.fit(X, U, C, X, terminal=np.ones(20, bool))
    assert m.n_iterations_ == 2


# ----------------------------------------------------------------- validation
def test_input_validation():
    X, U, C, XN = toy_data(100)
    m = toy_model("full", n_estimators=3)
    with pytest.raises(ValueError, match="length mismatch: X has 100 rows but U has 99"):
        m.fit(X, U[:-1], C, XN)
    with pytest.raises(ValueError, match="length mismatch: X has 100 rows but C has 98"):
        m.fit(X, U, C[:-2], XN)
    with pytest.raises(ValueError, match="length mismatch: X has 100 rows but X_next has 50"):
        m.fit(X, U, C, XN[:50])
    with pytest.raises(ValueError, match="length mismatch.*terminal"):
        m.fit(X, U, C, XN, terminal=np.zeros(3, bool))
    with pytest.raises(ValueError, match="X has 2 features but X_next has 3"):
        m.fit(X, U, C, np.column_stack([XN, XN[:, 0]]))
    Cn = C.copy()
    Cn[4] = np.nan
    with pytest.raises(ValueError, match="C contains 1 NaN"):
        m.fit(X, U, Cn, XN)
    with pytest.raises(ValueError, match="strategy"):
        toy_model("fast").fit(X, U, C, XN)
    with pytest.raises(ValueError, match="time_feature"):
        FittedQIteration(strategy="backward").fit(X, U, C, XN)
    with pytest.raises(ValueError, match="gamma"):
        toy_model("full", gamma=1.5).fit(X, U, C, XN)
    with pytest.raises(ValueError, match="n_iterations"):
        toy_model("full", n_iterations=0).fit(X, U, C, XN)
    with pytest.raises(ValueError, match="baseline_leaf"):
        toy_model("full", baseline_leaf=0).fit(X, U, C, XN)
    with pytest.raises(ValueError, match="time step t to t\\+1"):
        bad = XN.copy()
        bad[0, 0] += 1
        toy_model("backward").fit(X, U, C, bad)
    with pytest.raises(ValueError, match="integer time steps"):
        toy_model("backward").fit(X + 0.5, U, C, XN + 0.5)
    with pytest.raises(ValueError, match="must be terminal"):
        toy_model("backward").fit(X, U, C, XN, terminal=np.zeros(100, bool))
    fitted = toy_model("full", n_estimators=3).fit(X, U, C, XN)
    with pytest.raises(ValueError, match="features"):
        fitted.q_values(np.zeros((2, 3)))


def test_forest_predict_is_sklearns_bitwise():
    # the trees are summed without sklearn's Parallel (thread-safe warning filters), in the same order
    from dhn.aggregator.fqi import _forest_predict
    X, U, C, XN = toy_data(400)
    m = toy_model("full", n_estimators=7, n_iterations=2).fit(X, U, C, XN)
    Z = np.column_stack([X, U])
    np.testing.assert_array_equal(_forest_predict(m.estimator_, Z), m.estimator_.predict(Z))


# ------------------------------------------------------------------ known cost rate
@pytest.mark.parametrize("strategy", ["full", "backward"])
def test_cost_rate_reaches_dp_optimum(strategy):
    # the toy's cost is PRICE[t] x u plus the end penalty: the rate part is known, the penalty is learned
    X, U, C, XN = toy_data()
    m = toy_model(strategy, cost_rate=PRICE).fit(X, U, C, XN, cost_measure=U)
    V = toy_dp()
    starts = [(0, s) for s in range(S_MAX + 1)] + [(3, 0), (5, 2), (7, 1), (9, 3), (10, 0)]
    regret = [rollout(m, t0, s0) - V[t0, s0] for t0, s0 in starts]
    assert max(regret) <= 1e-6 + 0.5, regret


def test_cost_rate_q_is_rate_times_measure_plus_continuation():
    X, U, C, XN = toy_data(600)
    m = toy_model("backward", n_estimators=10, cost_rate=PRICE, baseline_leaf=10).fit(X, U, C, XN, cost_measure=U)
    grid = np.array([[t, s] for t in range(H) for s in range(S_MAX + 1)], float)
    Z = np.column_stack([np.repeat(grid, 2, axis=0), np.tile([0.0, 1.0], grid.shape[0])])
    measure = m.measure_estimator_.predict(Z).reshape(-1, 2)
    rest = m.estimator_.predict(Z).reshape(-1, 2)
    np.testing.assert_allclose(m.q_values(grid), PRICE[grid[:, 0].astype(int)][:, None] * measure + rest)
    # the measured quantity here is the action itself, and M learns it
    assert np.mean(np.abs(measure - [0.0, 1.0])) < 0.05 and np.all(measure[:, 1] - measure[:, 0] > 0.7)
    # the targets stay the Q targets (cost + bootstrap), whatever the decomposition
    plain = toy_model("backward", n_estimators=10, baseline_leaf=10).fit(X, U, C, XN)
    assert m.targets_.shape == plain.targets_.shape
    assert np.corrcoef(m.targets_, plain.targets_)[0, 1] > 0.95


def test_cost_rate_validation():
    X, U, C, XN = toy_data(100)
    with pytest.raises(ValueError, match="cost_rate needs time_feature"):
        FittedQIteration(strategy="full", cost_rate=PRICE).fit(X, U, C, XN, cost_measure=U)
    with pytest.raises(ValueError, match="fit needs cost_measure"):
        toy_model("full", n_estimators=3, cost_rate=PRICE).fit(X, U, C, XN)
    with pytest.raises(ValueError, match="X has 100 rows but cost_measure has 99"):
        toy_model("full", n_estimators=3, cost_rate=PRICE).fit(X, U, C, XN, cost_measure=U[:-1])
    with pytest.raises(ValueError, match="cost_rate"):
        toy_model("full", n_estimators=3, cost_rate=PRICE[:5]).fit(X, U, C, XN, cost_measure=U)
    with pytest.raises(ValueError, match="cost_measure contains 1 NaN"):
        bad = U.copy()
        bad[3] = np.nan
        toy_model("full", n_estimators=3, cost_rate=PRICE).fit(X, U, C, XN, cost_measure=bad)


# ---------------------------------------------------------------- exploration
def test_harmonic_temperature():
    assert harmonic_temperature(0, 2.0) == 2.0
    assert harmonic_temperature(3, 2.0) == 0.5
    assert harmonic_temperature(np.int64(9), 1.0) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        harmonic_temperature(-1, 1.0)
    with pytest.raises(ValueError):
        harmonic_temperature(1.5, 1.0)
    with pytest.raises(ValueError):
        harmonic_temperature(1, -1.0)


def test_q_spread_and_temperature_scaling():
    q = np.array([[0.0, 1.0, 3.0], [5.0, 5.0, 7.0], [1.0, 11.0, 2.0]])
    assert q_spread(q) == 3.0  # median of (3, 2, 10)
    assert q_spread(np.zeros((4, 1))) == 0.0
    assert absolute_temperature(0.5, 3.0) == 1.5
    assert absolute_temperature(0.0, 3.0) == 0.0
    assert absolute_temperature(1.0, 0.0) == np.inf
    assert absolute_temperature(harmonic_temperature(1, 2.0), 3.0) == 3.0


def test_the_false_delayed_warning_is_dropped_while_a_worker_has_emptied_the_filters():
    """sklearn warns "delayed should be used with Parallel" when a forest worker has just emptied the
    process-wide filter list (so no filter can hide it); the fit's showwarning hook drops that one warning,
    shows every other, and is gone after the fit."""
    import warnings

    from sklearn.utils.parallel import delayed

    from dhn.aggregator import fqi
    wrapped, args, kwargs = delayed(abs)(-3)          # called outside Parallel: sklearn's wrapper warns
    seen = []
    with warnings.catch_warnings():
        warnings.resetwarnings()                       # what a forest worker leaves behind
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, *rest, **kw: seen.append(str(message))
        with fqi._drop_delayed_warning():
            assert wrapped(*args, **kwargs) == 3
            warnings.warn("another warning", UserWarning, stacklevel=1)
        wrapped(*args, **kwargs)
    assert seen[0] == "another warning"
    assert len(seen) == 2 and "should be used with" in seen[1]
