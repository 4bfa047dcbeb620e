"""Fitted Q-iteration (Ernst et al., 2005) with extremely randomized trees, as a scikit-learn style estimator.

:class:`FittedQIteration` fits, from a batch of four-tuples ``(x, u, c, x')`` -- states ``X`` (n, k), applied
actions ``U`` (n,), costs ``C`` (n,), successor states ``X_next`` (n, k) and optionally ``terminal`` (n,) -- the
state-action cost-to-go ``Q(x, u)``: the cost from ``x`` when applying ``u`` now and acting optimally afterwards
(costs are minimised; a terminal transition's target is its cost, with no bootstrap).  It acts greedily
(``argmin_u Q`` over the candidate ``actions``, ties to the lowest index) or by a Boltzmann distribution on ``Q``.

Strategies:

``"full"`` -- Algorithm 1 as written
    ``Q_0 = 0``; ``n_iterations`` times: targets ``y = c + gamma * min_u' Q(x', u')``, then a fresh
    ``ExtraTreesRegressor`` fitted on ``([x, u], y)``.

``"backward"`` -- backward induction over the time feature, then a few iterations of Algorithm 1
    Needs the time step within the episode in column ``time_feature`` (integers ``0..horizon-1``), every
    non-terminal transition going from slice ``t`` to ``t+1`` and those out of slice ``horizon-1`` terminal (all
    checked).  1. Backward sweep, ``t = horizon-2 .. 0``: the targets of slice ``t`` are ``c + gamma * min_u'
    Q_window(x', u')``, with ``Q_window`` a small ensemble fitted on the ``window`` already-final later slices
    (on targets minus their per-slice mean, the mean of slice ``t+1`` added back: an action-independent shift).
    2. Refinement: a global ensemble fitted on all samples with the sweep's targets, then ``n_refine``
    iterations of Algorithm 1.  The result is an FQI iterate warm-started near the finite-horizon fixed point;
    ``n_iterations`` is not used and ``n_iterations_`` counts the slices swept plus the refinement iterations.

Options (both strategies):

``baseline_leaf``
    Every global ensemble becomes ``Q = V(x) + A(x, u)``: a state-only ensemble with leaves of at least
    ``baseline_leaf`` samples, then the ``[x, u]`` ensemble on what it leaves.  ``V`` changes no argmin; the
    backward sweep's window models stay single.
``cost_rate`` (with ``fit(..., cost_measure=m)``)
    For costs ``c = cost_rate[t] * m + rest``: ``Q(x, u) = r(x) M(x, u) + W(x, u)``, ``M`` regressing ``m`` on
    ``[x, u]`` once and the Q-iterations regressing only ``W = rest + gamma min_u' Q(x', u')``, so the known
    rate of the current step enters every action's value exactly.
``terminal`` (when not given)
    With ``time_feature`` set, transitions starting in the last slice (``time == horizon-1``) are terminal;
    ``"full"`` needs ``horizon`` for that, ``"backward"`` takes the largest time value + 1 when ``horizon`` is
    None.  Otherwise no transition is terminal.
``tol``
    Stop the Algorithm-1 iterations when the largest change of the targets is below it.

Determinism: every ensemble is seeded from ``random_state`` and predictions sum the trees in a fixed order
(sklearn's multi-threaded ``predict`` adds them in completion order), so a fixed ``random_state`` gives bitwise
identical results whatever ``n_jobs``.
"""

from __future__ import annotations

import numbers
import time as _time
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from joblib import effective_n_jobs
from sklearn.base import BaseEstimator
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from dhn.aggregator.exploration import boltzmann_probabilities, q_spread
from dhn.aggregator.forest import (
    _DELAYED_WARNING,
    _MAX_SEED,
    Additive,
    _drop_delayed_warning,
    _forest_predict,
    _SmallForest,
)

__all__ = ["FittedQIteration"]

_STRATEGIES = ("backward", "full")
# ensembles on fewer samples than this are fitted single-threaded: starting
# the worker threads costs more than it saves on a few hundred samples.
_PARALLEL_MIN_SAMPLES = 3000
# rows per chunk for parallel prediction
_PREDICT_CHUNK = 2048
# training states used to estimate q_spread_ after a fit
_SPREAD_SAMPLE = 2048


def _as_2d(name, a):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (n_samples, n_features), got shape {a.shape}")
    return a


def _as_1d(name, a):
    a = np.asarray(a, dtype=float)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array (n_samples,), got shape {a.shape}")
    return a


def _check_finite(name, a):
    if not np.all(np.isfinite(a)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise ValueError(f"{name} contains {bad} NaN or infinite value(s)")


def _check_four_tuples(X, U, C, X_next):
    """The four-tuples' arrays (2-D ``X``, ``X_next``, 1-D ``U``, ``C``) hold one or more rows, as many each, the
    same features in ``X`` and ``X_next``, and only finite values."""
    n, k = X.shape
    if n == 0:
        raise ValueError("X is empty: need at least one transition")
    for name, a in (("U", U), ("C", C), ("X_next", X_next)):
        if a.shape[0] != n:
            raise ValueError(f"length mismatch: X has {n} rows but {name} has {a.shape[0]}")
    if X_next.shape[1] != k:
        raise ValueError(f"X has {k} features but X_next has {X_next.shape[1]}")
    for name, a in (("X", X), ("U", U), ("C", C), ("X_next", X_next)):
        _check_finite(name, a)


class FittedQIteration(BaseEstimator):
    """Fitted Q-iteration with extremely randomized trees (cost minimisation).

    Parameters
    ----------
    actions : array-like of shape (n_actions,), default=None
        Candidate actions (e.g. CHP thermal power in kW) among which
        :meth:`greedy` and :meth:`boltzmann` choose, in this order (ties go to
        the lowest index).  ``None``: the sorted distinct values of ``U``.
    n_estimators : int, default=50
        Trees per ensemble (paper: 50).
    min_samples_leaf : int, default=2
        Minimum samples per leaf, ``n_min`` of Geurts et al. (paper: 2).
    max_features : int, float, str or None, default=None
        Features tried per split; ``None`` = all (Geurts et al.'s ``K = n``).
    n_iterations : int, default=96
        Q-iterations of ``"full"`` (paper: 96 for a one-day horizon).
    horizon : int or None, default=None
        Steps per episode (96 quarter-hours).  With ``time_feature`` it
        defines the terminal transitions when ``terminal`` is not given;
        ``"backward"`` infers it from the data when ``None``.
    time_feature : int or None, default=None
        Column of ``X`` holding the time step within the episode
        (``0..horizon-1``).  Required by ``"backward"``.
    strategy : {"backward", "full"}, default="backward"
        See the module docstring.
    n_jobs : int, default=1
        Threads for fitting and predicting the ensembles (``-1``: all cores).
    random_state : int, RandomState or None, default=None
        Seeds every ensemble; a fixed value makes ``fit`` deterministic.
    gamma : float, default=1.0
        Discount factor in ``[0, 1]`` (1: undiscounted finite horizon).
    window : int, default=4
        ``"backward"`` only: number of already-solved time slices the
        bootstrap model of each slice is fitted on in the sweep.
    n_refine : int, default=10
        ``"backward"`` only: iterations of Algorithm 1 after the sweep
        (0: the sweep's targets are fitted once and returned).
    baseline_leaf : int or None, default=None
        When set, every global ensemble is fitted in two parts: a state-only
        ensemble ``V(x)`` (leaves of at least ``baseline_leaf`` samples) on
        the targets, then the ``[x, u]`` ensemble on what ``V`` leaves
        unexplained; ``Q = V + A``.  ``V`` takes the large action-independent
        part of the cost-to-go (weather, season), so the splits of ``A`` are
        spent on what the action changes.  ``None``: one ensemble (Algorithm 1
        as written).
    cost_rate : array-like of shape (horizon,) or None, default=None
        Known cost per unit of ``cost_measure`` at each time step (column
        ``time_feature`` of ``X``); ``fit`` then needs ``cost_measure``, and
        ``C - cost_rate[t] * cost_measure`` is the part of the cost left to the
        trees.  See the module docstring.
    tol : float or None, default=None
        Stop the Algorithm-1 iterations (``"full"``, or the refinement of
        ``"backward"``) when the largest change of the targets between two
        iterations is below ``tol``.  ``None``: run them all.

    Attributes
    ----------
    actions_ : ndarray (n_actions,)
    estimator_ : ExtraTreesRegressor -- the final Q model, on ``[x, u]`` (with
        ``cost_rate``: the continuation ``W``)
    measure_estimator_ : the model ``M(x, u)`` of the measured quantity (``cost_rate`` set), else None
    targets_ : ndarray (n,) -- the regression targets ``estimator_`` was fitted on
    n_iterations_ : int -- Q-iterations done (``"full"``); slices swept plus
        refinement iterations (``"backward"``)
    n_samples_ : int
    n_features_in_ : int
    fit_time_s_ : float -- wall-clock seconds spent in :meth:`fit`
    q_spread_ : float -- median over training states of ``max_u Q - min_u Q``,
        the unit of the relative Boltzmann temperature (see
        :mod:`aggregator.exploration`)
    """

    def __init__(
        self,
        actions=None,
        n_estimators=50,
        min_samples_leaf=2,
        max_features=None,
        n_iterations=96,
        horizon=None,
        time_feature=None,
        strategy="backward",
        n_jobs=1,
        random_state=None,
        gamma=1.0,
        window=4,
        n_refine=10,
        baseline_leaf=None,
        cost_rate=None,
        tol=None,
    ):
        self.actions = actions
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.n_iterations = n_iterations
        self.horizon = horizon
        self.time_feature = time_feature
        self.strategy = strategy
        self.n_jobs = n_jobs
        self.random_state = random_state
        self.gamma = gamma
        self.window = window
        self.n_refine = n_refine
        self.baseline_leaf = baseline_leaf
        self.cost_rate = cost_rate
        self.tol = tol

    # ------------------------------------------------------------------ helpers
    def _validate_params(self):
        if self.strategy not in _STRATEGIES:
            raise ValueError(f"strategy must be one of {_STRATEGIES}, got {self.strategy!r}")
        for name, lo in (("n_estimators", 1), ("min_samples_leaf", 1), ("n_iterations", 1), ("window", 1),
                         ("n_refine", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        g = self.gamma
        if isinstance(g, bool) or not isinstance(g, numbers.Real) or not (0.0 <= float(g) <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {g!r}")
        if self.horizon is not None and (
            isinstance(self.horizon, bool) or not isinstance(self.horizon, numbers.Integral) or self.horizon < 1
        ):
            raise ValueError(f"horizon must be None or an integer >= 1, got {self.horizon!r}")
        b = self.baseline_leaf
        if b is not None and (isinstance(b, bool) or not isinstance(b, numbers.Integral) or b < 1):
            raise ValueError(f"baseline_leaf must be None or an integer >= 1, got {b!r}")
        if self.tol is not None and not (isinstance(self.tol, numbers.Real) and self.tol >= 0):
            raise ValueError(f"tol must be None or a number >= 0, got {self.tol!r}")
        if self.cost_rate is not None and self.time_feature is None:
            raise ValueError("cost_rate needs time_feature (the column of X holding the time step it is indexed by)")
        if self.strategy == "backward" and self.time_feature is None:
            raise ValueError(
                'strategy="backward" needs time_feature (the column of X holding the time step '
                'within the episode); use strategy="full" for problems without one'
            )

    def extra_trees(self, rs, Z, y, min_samples_leaf, n_jobs):
        """Extension point: one fitted ``ExtraTreesRegressor`` of this estimator's settings on ``(Z, y)`` with
        the given leaf size, its randomness drawn from ``rs``, set to predict on one thread."""
        # sklearn's threaded forest fit resets the process-wide warning filters from each worker
        # (a scikit-learn bug): two workers at once can leave them emptied for good, and every later
        # task then warns that `delayed` was used without `Parallel`.  Fitting inside catch_warnings puts
        # the caller's filters back afterwards; the filter added here hides that one false warning while the
        # filters hold, and _drop_delayed_warning while a worker has them emptied.
        with warnings.catch_warnings(), _drop_delayed_warning():
            warnings.filterwarnings("ignore", message=_DELAYED_WARNING, category=UserWarning)
            model = ExtraTreesRegressor(
                n_estimators=self.n_estimators,
                min_samples_leaf=min_samples_leaf,
                max_features=self.max_features,
                n_jobs=n_jobs,
                random_state=rs.randint(_MAX_SEED),
            ).fit(Z, y)
        # predict single-threaded per row chunk (see _predict): bitwise reproducible
        return model.set_params(n_jobs=1)

    def fit_forest(self, rs, Z, y):
        """Extension point (override to change the regression): a fresh ``ExtraTreesRegressor`` on ``(Z, y)``,
        set up for deterministic prediction (with ``baseline_leaf``: a state-only one plus one on the residual,
        see :class:`Additive`)."""
        n_jobs = self.n_jobs if Z.shape[0] >= _PARALLEL_MIN_SAMPLES else 1
        if self.baseline_leaf is None:
            return self.extra_trees(rs, Z, y, self.min_samples_leaf, n_jobs)
        base = self.extra_trees(rs, Z[:, :-1], y, self.baseline_leaf, n_jobs)
        residual = self.extra_trees(rs, Z, y - self._predict(base, Z[:, :-1]), self.min_samples_leaf, n_jobs)
        return Additive(base, residual)

    def _predict(self, model, Z):
        """Deterministic prediction, parallel over row chunks."""
        n_jobs = effective_n_jobs(self.n_jobs)
        if n_jobs <= 1 or Z.shape[0] < 4 * _PREDICT_CHUNK:
            return _forest_predict(model, Z)
        chunks = np.array_split(np.arange(Z.shape[0]), min(n_jobs * 4, Z.shape[0] // _PREDICT_CHUNK))
        # plain threads, not sklearn's Parallel: its per-call wrapper resets the process-wide warning filters
        # while the forest's own (nested) Parallel in another thread reads them, a race that warned once per chunk
        with ThreadPoolExecutor(max_workers=n_jobs) as pool:
            parts = list(pool.map(lambda idx: _forest_predict(model, Z[idx]), chunks))
        return np.concatenate(parts)

    def _predict_all_actions(self, model, X, actions):
        m, a = X.shape[0], actions.shape[0]
        Z = np.column_stack([np.repeat(X, a, axis=0), np.tile(actions, m)])
        if isinstance(model, Additive):  # V(x) once per state, not once per action
            return self._predict(model.residual, Z).reshape(m, a) + self._predict(model.base, X)[:, None]
        return self._predict(model, Z).reshape(m, a)

    def _iterate(self, rs, Z, C, X_next, boot, y, model, n_iter, known_next=0.0):
        """Algorithm 1 iterations from ``model`` (fitted on targets ``y``); returns (model, y, done).
        ``known_next``: the known cost part ``r(x') M(x', u')`` of the successors (rows of ``boot``)."""
        Xb = X_next[boot]
        done = 0
        for _ in range(n_iter):
            y_new = C.copy()
            if Xb.shape[0]:
                q_next = self._predict_all_actions(model, Xb, self.actions_) + known_next
                y_new[boot] += self.gamma * q_next.min(axis=1)
            change = float(np.max(np.abs(y_new - y)))
            y = y_new
            model = self.fit_forest(rs, Z, y)
            done += 1
            if self.tol is not None and change < self.tol:
                break
        return model, y, done

    # ---------------------------------------------------------------------- fit
    def _rates(self, X):
        """The known cost rate ``cost_rate[t]`` of each row of ``X``."""
        t = np.rint(X[:, self.time_feature]).astype(np.int64)
        if np.any(t < 0) or np.any(t >= self.cost_rate_.size):
            raise ValueError(f"time_feature values must lie in 0..{self.cost_rate_.size - 1} to look up cost_rate")
        return self.cost_rate_[t]

    def fit(self, X, U, C, X_next, terminal=None, cost_measure=None):
        """Fit Q from four-tuples ``(X, U, C, X_next)``.

        Parameters
        ----------
        X : (n, k) states; U : (n,) applied actions (any real values);
        C : (n,) costs; X_next : (n, k) successor states;
        terminal : (n,) bool or None -- the transition ends the episode (its
            target is ``C``, no bootstrap).  See the module docstring for the
            default.
        cost_measure : (n,) or None -- the measured quantity whose known rate
            is ``cost_rate`` (required with ``cost_rate``, ignored without).

        Returns
        -------
        self
        """
        t0 = _time.perf_counter()
        self._validate_params()
        X = _as_2d("X", X)
        X_next = _as_2d("X_next", X_next)
        U = _as_1d("U", U)
        C = _as_1d("C", C)
        _check_four_tuples(X, U, C, X_next)
        n, k = X.shape
        self._check_time_feature(k)
        terminal = self._terminal_mask(X, terminal)
        actions = self._candidate_actions(U)

        self.actions_ = actions
        self.n_features_in_ = k
        self.n_samples_ = n
        rs = check_random_state(self.random_state)
        Z = np.column_stack([X, U])
        boot = ~terminal
        known_next, C_fit = self._fit_known_cost(rs, X, Z, C, X_next, boot, cost_measure)

        if self.strategy == "full":
            # Q_0 = 0: the first targets are the costs
            model = self.fit_forest(rs, Z, C_fit)
            model, y, done = self._iterate(rs, Z, C_fit, X_next, boot, C_fit.copy(), model, self.n_iterations - 1,
                                           known_next)
            done += 1
        else:
            y, swept = self._backward_sweep(rs, X, Z, C_fit, X_next, boot, known_next)
            model = self.fit_forest(rs, Z, y)
            model, y, done = self._iterate(rs, Z, C_fit, X_next, boot, y, model, self.n_refine, known_next)
            done += swept
        self.estimator_ = model
        self.targets_ = y + (C - C_fit)
        self.n_iterations_ = int(done)
        self.q_spread_ = self._training_q_spread(X)
        self.fit_time_s_ = _time.perf_counter() - t0
        return self

    def _check_time_feature(self, k):
        """``time_feature`` (if set) must be a column index of the ``k`` features."""
        tf = self.time_feature
        if tf is not None:
            if isinstance(tf, bool) or not isinstance(tf, numbers.Integral) or not (0 <= tf < k):
                raise ValueError(f"time_feature must be a column index of X (0..{k - 1}), got {tf!r}")

    def _terminal_mask(self, X, terminal):
        """The boolean terminal flag of each transition: ``terminal`` checked, else the module docstring's default."""
        n = X.shape[0]
        tf = self.time_feature
        if terminal is None:
            horizon = self.horizon
            if horizon is None and tf is not None and self.strategy == "backward":
                horizon = int(np.rint(X[:, tf].max())) + 1
            if tf is not None and horizon is not None:
                terminal = X[:, tf] >= horizon - 1 - 1e-9
            else:
                terminal = np.zeros(n, dtype=bool)
        else:
            terminal = np.asarray(terminal)
            if terminal.ndim != 1 or terminal.shape[0] != n:
                raise ValueError(f"length mismatch: X has {n} rows but terminal has shape {terminal.shape}")
            if terminal.dtype != bool:
                if not np.all(np.isin(terminal, (0, 1))):
                    raise ValueError("terminal must be boolean (or 0/1)")
                terminal = terminal.astype(bool)
        return terminal

    def _candidate_actions(self, U):
        """The candidate actions: ``actions`` checked, or the sorted distinct values of ``U``."""
        if self.actions is None:
            return np.unique(U)
        actions = np.asarray(self.actions, dtype=float).ravel()
        if actions.size == 0:
            raise ValueError("actions must contain at least one action")
        _check_finite("actions", actions)
        return actions

    def _fit_known_cost(self, rs, X, Z, C, X_next, boot, cost_measure):
        """With ``cost_rate``: fit ``measure_estimator_`` (``M``) and return ``(known_next, C_fit)``, the known cost
        ``r(x') M(x', u')`` of the successors (rows of ``boot``, one column per action) and the cost left to the
        trees; without: ``(0.0, C)``."""
        self.measure_estimator_ = None
        known_next, C_fit = 0.0, C
        if self.cost_rate is not None:
            n = X.shape[0]
            self.cost_rate_ = np.asarray(self.cost_rate, dtype=float).ravel()
            _check_finite("cost_rate", self.cost_rate_)
            if cost_measure is None:
                raise ValueError("cost_rate is set: fit needs cost_measure (the quantity the rate prices)")
            m = _as_1d("cost_measure", cost_measure)
            if m.shape[0] != n:
                raise ValueError(f"length mismatch: X has {n} rows but cost_measure has {m.shape[0]}")
            _check_finite("cost_measure", m)
            # Q = r(x) M(x, u) + W(x, u): M fitted once; the iterations regress only W (on the rest of the cost)
            self.measure_estimator_ = self.fit_forest(rs, Z, m)
            Xb = X_next[boot]
            known_next = np.zeros((0, self.actions_.size))
            if Xb.shape[0]:
                known_next = self._rates(Xb)[:, None] * self._predict_all_actions(self.measure_estimator_, Xb,
                                                                                   self.actions_)
            C_fit = C - self._rates(X) * m
        return known_next, C_fit

    def _training_q_spread(self, X):
        """The typical Q spread across actions on (a sample of) the training states ``X``."""
        n = X.shape[0]
        idx = np.arange(n)
        if n > _SPREAD_SAMPLE:
            idx = np.sort(check_random_state(0).choice(n, _SPREAD_SAMPLE, replace=False))
        return q_spread(self.q_values(X[idx]))

    def _backward_sweep(self, rs, X, Z, C, X_next, boot, known_next=0.0):
        """Phase 1 of ``"backward"``: targets by backward induction over time slices (``known_next``: as in
        :meth:`_iterate`, rows of ``boot``)."""
        tf = self.time_feature
        tcol = X[:, tf]
        t_int = np.rint(tcol)
        if np.any(np.abs(tcol - t_int) > 1e-6) or np.any(t_int < 0):
            raise ValueError(
                f'strategy="backward": column {tf} of X (time_feature) must hold integer time steps >= 0'
            )
        t_int = t_int.astype(np.int64)
        horizon = int(self.horizon) if self.horizon is not None else int(t_int.max()) + 1
        if t_int.max() >= horizon:
            raise ValueError(
                f'strategy="backward": time_feature values must be < horizon={horizon}, got {t_int.max()}'
            )
        if np.any(boot):
            wrong = np.abs(X_next[boot, tf] - (tcol[boot] + 1)) > 1e-6
            if np.any(wrong):
                raise ValueError(
                    f'strategy="backward": {int(wrong.sum())} non-terminal transition(s) do not go from time '
                    f"step t to t+1 (time_feature column {tf}); mark episode ends as terminal or use "
                    'strategy="full"'
                )
            if np.any(t_int[boot] >= horizon - 1):
                raise ValueError(
                    f'strategy="backward": transitions from the last time step (horizon-1={horizon - 1}) '
                    "must be terminal"
                )

        y = C.copy()
        # row of each boot sample in known_next
        krow = np.cumsum(boot) - 1
        order = np.argsort(t_int, kind="stable")
        start = np.searchsorted(t_int[order], np.arange(horizon + 1), side="left")  # slice t: start[t]:start[t+1]
        present = np.zeros(horizon, dtype=bool)
        present[np.unique(t_int)] = True
        slices = np.flatnonzero(present)[::-1]  # latest first
        offsets = np.zeros(horizon)  # per-slice mean of the final targets
        n_threads = effective_n_jobs(self.n_jobs)
        pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
        try:
            for t in slices:
                members = order[start[t] : start[t + 1]]
                upd = members[boot[members]]
                if upd.size:
                    # already-final slices t+1 .. t+window (if slices are missing
                    # from the data: the nearest later populated ones)
                    later = slices[slices > t][::-1]
                    if later.size == 0:
                        raise ValueError(
                            f'strategy="backward": transitions at time step {t} are not terminal but there is '
                            "no data at later time steps to bootstrap from"
                        )
                    later = later[: self.window]
                    later = later[later <= max(t + self.window, later[0])]
                    win = np.concatenate([order[start[s] : start[s + 1]] for s in later])
                    model = _SmallForest(
                        self.n_estimators, self.min_samples_leaf, self.max_features, rs.randint(_MAX_SEED), pool
                    ).fit(Z[win], y[win] - offsets[t_int[win]])
                    q_next = self._predict_all_actions(model, X_next[upd], self.actions_)
                    if not np.isscalar(known_next):
                        q_next = q_next + known_next[krow[upd]]
                    s_next = np.rint(X_next[upd, tf]).astype(np.int64)
                    off_next = np.where(present[s_next], offsets[s_next], offsets[later[0]])
                    y[upd] = C[upd] + self.gamma * (q_next.min(axis=1) + off_next)
                offsets[t] = y[members].mean()
        finally:
            if pool is not None:
                pool.shutdown()
        return y, int(slices.size)

    # ----------------------------------------------------------------- predict
    def _check_X(self, X):
        check_is_fitted(self, "estimator_")
        X = _as_2d("X", X)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features but the model was fitted with {self.n_features_in_}")
        _check_finite("X", X)
        return X

    def q_values(self, X):
        """Predicted cost-to-go ``Q(x, u)`` for every candidate action: ``(m, n_actions)``."""
        X = self._check_X(X)
        if X.shape[0] == 0:
            return np.zeros((0, self.actions_.size))
        q = self._predict_all_actions(self.estimator_, X, self.actions_)
        if getattr(self, "measure_estimator_", None) is not None:
            q = q + self._rates(X)[:, None] * self._predict_all_actions(self.measure_estimator_, X, self.actions_)
        return q

    def greedy(self, X):
        """``argmin_u Q(x, u)`` for each row of ``X`` (ties: lowest action index)."""
        q = self.q_values(X)
        return self.actions_[np.argmin(q, axis=1)]

    def boltzmann(self, X, tau, rng=None):
        """Sample actions with ``P(u|x) ∝ exp(-(Q(x,u) - min_u Q(x,u)) / tau)``.

        ``tau`` is in Q units (euro); ``tau <= 0`` is greedy.  To use a
        unit-free temperature multiply it by ``self.q_spread_`` (see
        :func:`dhn.aggregator.exploration.absolute_temperature`).  ``rng`` is a
        ``numpy.random.Generator``, a ``RandomState``, a seed or ``None``.
        """
        q = self.q_values(X)
        tau = float(tau)
        if np.isnan(tau):
            raise ValueError("tau must not be NaN")
        if tau <= 0:
            return self.actions_[np.argmin(q, axis=1)]
        if not isinstance(rng, (np.random.Generator, np.random.RandomState)):
            rng = np.random.default_rng(rng)
        p = boltzmann_probabilities(q, tau)
        cdf = np.cumsum(p, axis=1)
        r = rng.random(q.shape[0]) * cdf[:, -1]
        idx = np.minimum((cdf <= r[:, None]).sum(axis=1), q.shape[1] - 1)
        return self.actions_[idx]

