"""Fitted Q-iteration (Ernst et al., 2005) with extremely randomized trees.

This is Step 2 of the paper's controller ("Batch Reinforcement Learning",
Algorithm 1): from a batch of four-tuples ``(x, u, c, x')`` build an
approximation of the state-action cost-to-go ``Q(x, u)`` and act greedily
(``argmin_u Q``) or with a Boltzmann distribution on it.  Costs are
*minimised*: ``Q`` is the cost from ``x`` when applying ``u`` now and acting
optimally afterwards.

Two strategies are provided.

``strategy="full"`` -- Algorithm 1 as written (the paper's reference)
    ``Q_0 = 0``; for ``l = 1..n_iterations``: targets
    ``y = c + gamma * min_u' Q_{l-1}(x', u')`` (no bootstrap for terminal
    transitions), then a fresh ``ExtraTreesRegressor`` is fitted on
    ``([x, u], y)``.  With the paper's settings (50 trees, ``n_min = 2``, 96
    refits for a one-day horizon) that is 96 fits on all the data and 96
    predictions of all successors for every action.

``strategy="backward"`` -- backward induction over the time feature, then a
few iterations of Algorithm 1
    For the paper's problem the state holds the quarter-hour of the day
    (``time_feature``, values ``0..horizon-1``) and each day is an episode
    (the transition out of quarter ``horizon-1`` is terminal).  The
    finite-horizon Bellman equation then decouples by time slice:
    ``Q(x_t, u) = c + gamma * min_u' Q(x_{t+1}, u')`` involves only the next
    slice, and the last slice has ``Q = c``.  Algorithm 1 from ``Q_0 = 0``
    needs ``horizon`` iterations only because each iteration carries the
    end-of-day information back by one slice (after iteration ``l`` just the
    targets of the last ``l`` slices are right), and each of them refits
    everything.  We get there faster in two phases:

    1. *Backward sweep* (cheap): for ``t = horizon-2, ..., 0`` the targets of
       the later slices are final, so fit a small ensemble on the samples of
       the ``window`` slices ``t+1 .. t+window`` only and set the targets of
       slice ``t`` to ``c + gamma * min_u' Q_window(x', u')``.  These targets
       pool slices whose cost-to-go differ by about one step of cost each;
       the window model is fitted on targets minus their per-slice mean and
       the mean of slice ``t+1`` is added back (an action-independent shift,
       so no argmin changes; it removes the level bias a one-sided window
       would otherwise accumulate over 96 steps).  Cost: ``horizon`` fits on
       ``window/horizon`` of the data, and predictions for one slice of
       successors each.
    2. *Refinement* (the paper's algorithm): a global ensemble is fitted on
       all samples with the sweep's targets, then ``n_refine`` iterations of
       Algorithm 1 follow on all data.  The returned Q is therefore an FQI
       iterate ``T^n_refine Q_sweep`` -- exactly the ``"full"`` procedure
       with its first iterations replaced by a warm start that already holds
       (approximately) the converged targets.

    Why both phases: in exact dynamic programming with time in the state,
    ``K`` iterations from any starting point make the last ``K`` slices exact
    and leave each earlier slice ``t`` depending on the start only through
    slice ``t+K``; the sweep provides a start close to the fixed point, so
    few iterations are needed.  The refinement matters because the all-data
    ensemble pools neighbouring time slices on *both* sides of ``t+1``,
    giving bootstrap values with less variance (hence less of the optimistic
    bias of ``min`` over noisy estimates) and less one-sided time bias than
    the window models.

    Measured with ``bench/bench_fqi.py`` (7,680 transitions, 5 features,
    12 actions, 3 fit seeds, 60 held-out days): "full" 431.1 EUR/day,
    "backward" 432.8 (+0.4 %), the sweep alone 437.7 (+1.5 %), for 75 vs 11
    CPU-seconds.  The remaining ~0.4 % gap did not close with more
    refinement (``n_refine`` 16 or 24 gave +0.2 to +0.7 % on two datasets)
    and grew with larger windows (8, 16 slices: +1 %): the buildings keep
    heat for many hours, so a decision depends on the value function far
    ahead, which beyond ``t+n_refine`` still comes from the one-sided
    window models.  Use ``strategy="full"`` when the fit time is not a
    constraint.

    Requirements (checked): ``time_feature`` is given, the time column holds
    integers ``0..horizon-1``, and every non-terminal transition goes from
    slice ``t`` to slice ``t+1``.  ``n_iterations`` is not used;
    ``n_iterations_`` counts the slices swept plus the refinement iterations.

``baseline_leaf`` (both strategies): every global ensemble becomes ``Q = V(x) + A(x, u)``, a
state-only ensemble with large leaves fitted first and the ``[x, u]`` ensemble fitted on what it
leaves.  ``V`` changes no argmin; it lets the ``[x, u]`` trees spend their splits on the action
instead of on an action-independent offset (on the DHN: weather and season move the cost-to-go
by tens of euro, the action by about one).  The backward sweep's window models stay single.

``cost_rate`` (both strategies): when the cost holds a known rate times a measured quantity,
``c = cost_rate[t] * m + rest`` (on the DHN: the quarter's heat price times the delivered power,
and no rest), pass the rates per time step and ``fit(..., cost_measure=m)``.  Then
``Q(x, u) = r(x) M(x, u) + W(x, u)``: ``M`` regresses the measured quantity on ``[x, u]`` once (it
does not depend on the prices), and the Q-iterations regress only ``W = rest + gamma min_u' Q(x', u')``.
The price of the current step then enters every action's value exactly, instead of through tree leaves
that pool steps with other prices; this is the "cost function is known, only the dynamics are learned" of the
issue, applied inside the regression as well as to the stored costs.

``terminal``: when not given and ``time_feature`` is set, transitions starting
in the last slice (``time == horizon-1``) are terminal (one day = one episode,
the paper's ``T``-stage return); ``"full"`` needs ``horizon`` for that,
``"backward"`` takes the largest time value + 1 when ``horizon`` is None.
Otherwise no transition is terminal.

Determinism: all ensembles are seeded from ``random_state`` and predictions
are summed in a fixed order (sklearn's multi-threaded ``predict`` adds the
trees in completion order, which changes the last bits from run to run and,
through later split choices, the fitted policy), so a fixed ``random_state``
gives bitwise identical results, whatever ``n_jobs``.
"""

from __future__ import annotations

import contextlib
import numbers
import re
import time as _time
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from joblib import effective_n_jobs
from numba import njit
from sklearn import config_context
from sklearn.base import BaseEstimator
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.tree import ExtraTreeRegressor
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from dhn.aggregator.exploration import boltzmann_probabilities, q_spread

__all__ = ["FittedQIteration"]

_STRATEGIES = ("backward", "full")
_MAX_SEED = np.iinfo(np.int32).max
# ensembles on fewer samples than this are fitted single-threaded: starting
# the worker threads costs more than it saves on a few hundred samples.
_PARALLEL_MIN_SAMPLES = 3000
# rows per chunk for parallel prediction
_PREDICT_CHUNK = 2048
# the message sklearn's Parallel workers warn with when they find the warning filters emptied
_DELAYED_WARNING = ".*sklearn.utils.parallel.delayed. should be used with"
_DELAYED_RE = re.compile(_DELAYED_WARNING)
# training states used to estimate q_spread_ after a fit
_SPREAD_SAMPLE = 2048


@contextlib.contextmanager
def _drop_delayed_warning():
    """Drop sklearn's false "delayed should be used with Parallel" warning in ``warnings.showwarning``.

    A filter cannot: the warning is raised exactly when a forest worker has emptied the process-wide filter
    list (sklearn's Parallel captures that list by reference and each worker resets it in place), and
    ``showwarning`` is the one hook the workers' ``catch_warnings`` blocks save and restore unchanged."""
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not (issubclass(category, UserWarning) and _DELAYED_RE.search(str(message))):
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown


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


class _SmallForest:
    """Extremely randomized trees for the many small fits of the backward sweep.

    The same trees as ``ExtraTreesRegressor`` (``ExtraTreeRegressor``, no
    bootstrap, prediction = mean over trees), without the forest's per-tree
    ``clone``/``set_params`` overhead, which dominates on a few hundred
    samples.  Not exposed: the fitted policy is always a real
    ``ExtraTreesRegressor`` (``FittedQIteration.estimator_``).
    """

    def __init__(self, n_estimators, min_samples_leaf, max_features, seed, pool=None):
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.seed = seed
        self.pool = pool

    def _one(self, seed, Z32, y):
        with config_context(skip_parameter_validation=True, assume_finite=True):
            t = ExtraTreeRegressor(
                min_samples_leaf=self.min_samples_leaf, max_features=self.max_features, random_state=int(seed)
            )
            t.fit(Z32, y, check_input=False)
        return t

    def fit(self, Z, y):
        Z32 = np.ascontiguousarray(Z, dtype=np.float32)
        y = np.ascontiguousarray(y, dtype=np.float64)
        seeds = np.random.RandomState(self.seed).randint(_MAX_SEED, size=self.n_estimators)
        if self.pool is not None:
            self.trees_ = list(self.pool.map(lambda s: self._one(s, Z32, y), seeds))
        else:
            self.trees_ = [self._one(s, Z32, y) for s in seeds]
        return self

    def predict(self, Z):
        return _mean_of_trees(self.trees_, Z)


class _Additive:
    """``Q(x, u) = V(x) + A(x, u)``: a state-only ensemble plus one on ``[x, u]`` (last column ``u``)."""

    def __init__(self, base, residual):
        self.base = base
        self.residual = residual

    def predict(self, Z):
        return _forest_predict(self.base, Z[:, :-1]) + _forest_predict(self.residual, Z)


def _mean_of_trees(trees, Z):
    """The mean prediction of ``trees``, summed in their order (deterministic), without sklearn's ``Parallel``."""
    Z32 = np.ascontiguousarray(Z, dtype=np.float32)
    out = np.zeros(Z32.shape[0])
    with config_context(skip_parameter_validation=True, assume_finite=True):
        for t in trees:
            out += t.predict(Z32, check_input=False)
    out /= len(trees)
    return out


def _forest_predict(model, Z):
    """``model.predict(Z)``; for an ``ExtraTreesRegressor`` the mean of its trees summed here in their
    order, as its own single-job predict does (bitwise the same), but without sklearn's ``Parallel``:
    run from several threads at once, that swaps the process-wide warning filters under the other
    threads' feet and they warn that ``delayed`` was used without ``Parallel``."""
    if not isinstance(model, ExtraTreesRegressor):
        return model.predict(Z)
    return _mean_of_trees(model.estimators_, Z)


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

    def _extra_trees(self, rs, Z, y, min_samples_leaf, n_jobs):
        # sklearn's threaded forest fit resets the process-wide warning filters from each worker
        # (scikit-learn issue 32631): two workers at once can leave them emptied for good, and every later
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

    def _fit_forest(self, rs, Z, y):
        """A fresh ``ExtraTreesRegressor`` on ``(Z, y)``, set up for deterministic prediction
        (with ``baseline_leaf``: a state-only one plus one on the residual, see :class:`_Additive`)."""
        n_jobs = self.n_jobs if Z.shape[0] >= _PARALLEL_MIN_SAMPLES else 1
        if self.baseline_leaf is None:
            return self._extra_trees(rs, Z, y, self.min_samples_leaf, n_jobs)
        base = self._extra_trees(rs, Z[:, :-1], y, self.baseline_leaf, n_jobs)
        residual = self._extra_trees(rs, Z, y - self._predict(base, Z[:, :-1]), self.min_samples_leaf, n_jobs)
        return _Additive(base, residual)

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
        if isinstance(model, _Additive):  # V(x) once per state, not once per action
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
            model = self._fit_forest(rs, Z, y)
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
        tf = self.time_feature
        if tf is not None:
            if isinstance(tf, bool) or not isinstance(tf, numbers.Integral) or not (0 <= tf < k):
                raise ValueError(f"time_feature must be a column index of X (0..{k - 1}), got {tf!r}")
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

        if self.actions is None:
            actions = np.unique(U)
        else:
            actions = np.asarray(self.actions, dtype=float).ravel()
            if actions.size == 0:
                raise ValueError("actions must contain at least one action")
            _check_finite("actions", actions)

        self.actions_ = actions
        self.n_features_in_ = k
        self.n_samples_ = n
        rs = check_random_state(self.random_state)
        Z = np.column_stack([X, U])
        boot = ~terminal
        self.measure_estimator_ = None
        known_next, C_fit = 0.0, C
        if self.cost_rate is not None:
            self.cost_rate_ = np.asarray(self.cost_rate, dtype=float).ravel()
            _check_finite("cost_rate", self.cost_rate_)
            if cost_measure is None:
                raise ValueError("cost_rate is set: fit needs cost_measure (the quantity the rate prices)")
            m = _as_1d("cost_measure", cost_measure)
            if m.shape[0] != n:
                raise ValueError(f"length mismatch: X has {n} rows but cost_measure has {m.shape[0]}")
            _check_finite("cost_measure", m)
            # Q = r(x) M(x, u) + W(x, u): M fitted once; the iterations regress only W (on the rest of the cost)
            self.measure_estimator_ = self._fit_forest(rs, Z, m)
            Xb = X_next[boot]
            known_next = np.zeros((0, actions.size))
            if Xb.shape[0]:
                known_next = self._rates(Xb)[:, None] * self._predict_all_actions(self.measure_estimator_, Xb,
                                                                                   actions)
            C_fit = C - self._rates(X) * m

        if self.strategy == "full":
            # Q_0 = 0: the first targets are the costs
            model = self._fit_forest(rs, Z, C_fit)
            model, y, done = self._iterate(rs, Z, C_fit, X_next, boot, C_fit.copy(), model, self.n_iterations - 1,
                                           known_next)
            done += 1
        else:
            y, swept = self._backward_sweep(rs, X, Z, C_fit, X_next, boot, known_next)
            model = self._fit_forest(rs, Z, y)
            model, y, done = self._iterate(rs, Z, C_fit, X_next, boot, y, model, self.n_refine, known_next)
            done += swept
        self.estimator_ = model
        self.targets_ = y + (C - C_fit)
        self.n_iterations_ = int(done)

        # typical Q spread across actions on (a sample of) the training states
        idx = np.arange(n)
        if n > _SPREAD_SAMPLE:
            idx = np.sort(check_random_state(0).choice(n, _SPREAD_SAMPLE, replace=False))
        self.q_spread_ = q_spread(self.q_values(X[idx]))
        self.fit_time_s_ = _time.perf_counter() - t0
        return self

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


# ---------------------------------------------------------------------- records (no pickle)
POLICY_SCHEMA = 1
"""Version of the policy state below (`policy_state`); docs/PROTOCOL.md, "Records"."""
POLICY_KIND = "fqi-policy"
_FITTED = ("actions_", "n_features_in_", "n_samples_", "n_iterations_", "q_spread_", "fit_time_s_", "targets_",
           "cost_rate_")


class ArrayForest:
    """A fitted regression-tree ensemble held as plain arrays, predicting bitwise as :func:`_mean_of_trees`.

    The trees' nodes are concatenated, tree ``t`` owning nodes ``offsets[t]:offsets[t+1]``; per node
    (indices local to its tree, ``-1`` for none): ``left``, ``right`` (children), ``feature``,
    ``threshold`` (go left when ``float32(x[feature]) <= threshold``, NaN goes left when
    ``missing_left``), ``value`` (the leaf's prediction).  A tree predicts the value of the leaf a row
    reaches; the ensemble sums the trees in their order and divides by their number, in float64, as
    sklearn's trees do on float32 inputs.
    """

    def __init__(self, n_features: int, offsets, left, right, feature, threshold, value, missing_left):
        self.n_features = int(n_features)
        self.offsets = np.asarray(offsets, dtype=np.int64)
        left = np.asarray(left, dtype=np.int64)
        right = np.asarray(right, dtype=np.int64)
        self.feature = np.asarray(feature, dtype=np.int64)
        self.threshold = np.asarray(threshold, dtype=np.float64)
        self.value = np.asarray(value, dtype=np.float64)
        self.missing_left = np.asarray(missing_left, dtype=bool)
        n = left.shape[0]
        o = self.offsets
        if (o.ndim != 1 or o.size < 2 or o[0] != 0 or o[-1] != n or np.any(np.diff(o) < 1)
                or any(a.shape != (n,) for a in (right, self.feature, self.threshold, self.value, self.missing_left))):
            raise ValueError("forest arrays: inconsistent lengths or tree offsets")
        tree = np.repeat(np.arange(o.size - 1), np.diff(o))
        local = np.arange(n) - o[tree]
        size = np.diff(o)[tree]
        inner = left >= 0
        # children come after their parent inside the same tree (so every descent ends at a leaf)
        if (np.any((left < 0) != (right < 0)) or np.any(left[inner] <= local[inner])
                or np.any(right[inner] <= local[inner]) or np.any(left[inner] >= size[inner])
                or np.any(right[inner] >= size[inner]) or np.any(self.feature[inner] < 0)
                or np.any(self.feature[inner] >= self.n_features)):
            raise ValueError("forest arrays: a node points outside its tree or to a missing feature")
        self.left_local, self.right_local = left, right
        self._left = np.where(inner, left + o[tree], -1)
        self._right = np.where(inner, right + o[tree], -1)
        self._feature = np.where(inner, self.feature, 0)

    @property
    def n_trees(self) -> int:
        return self.offsets.size - 1

    @classmethod
    def from_trees(cls, trees, n_features: int) -> ArrayForest:
        """The arrays of sklearn decision trees (``estimators_`` of an ExtraTreesRegressor), single output."""
        parts = [t.tree_ for t in trees]
        if any(p.n_outputs != 1 for p in parts):
            raise ValueError("only single-output regression trees are recorded")
        sizes = [p.node_count for p in parts]
        cat = np.concatenate
        return cls(n_features, np.r_[0, np.cumsum(sizes)], cat([p.children_left for p in parts]),
                   cat([p.children_right for p in parts]), cat([p.feature for p in parts]),
                   cat([p.threshold for p in parts]), cat([p.value[:, 0, 0] for p in parts]),
                   cat([p.missing_go_to_left for p in parts]))

    def to_state(self) -> dict:
        return {"type": "trees", "n_features": self.n_features, "offsets": self.offsets,
                "left": self.left_local.astype(np.int32), "right": self.right_local.astype(np.int32),
                "feature": self.feature.astype(np.int32), "threshold": self.threshold, "value": self.value,
                "missing_left": self.missing_left.astype(np.uint8)}

    @classmethod
    def from_state(cls, st: dict) -> ArrayForest:
        return cls(st["n_features"], st["offsets"], st["left"], st["right"], st["feature"], st["threshold"],
                   st["value"], st["missing_left"])

    def predict(self, Z) -> np.ndarray:
        Z32 = np.ascontiguousarray(Z, dtype=np.float32)
        if Z32.ndim != 2 or Z32.shape[1] != self.n_features:
            raise ValueError(f"forest of {self.n_features} features given an array of shape {Z32.shape}")
        out = np.zeros(Z32.shape[0])
        _descend(Z32, self.offsets, self._left, self._right, self._feature, self.threshold, self.missing_left,
                 self.value, out)
        out /= self.n_trees
        return out


@njit(cache=True, nogil=True)
def _descend(Z32, offsets, left, right, feature, threshold, missing_left, value, out):
    """For each tree in order and each row, the value of the leaf the row reaches added to out[row]; a row goes
    left when float64(its float32 feature) <= threshold (NaN: when missing_left), as sklearn's trees do."""
    for t in range(offsets.size - 1):
        root = offsets[t]
        for i in range(Z32.shape[0]):
            nd = root
            while left[nd] >= 0:
                x = Z32[i, feature[nd]]
                if np.isnan(x):
                    go_left = missing_left[nd]
                else:
                    go_left = np.float64(x) <= threshold[nd]
                nd = left[nd] if go_left else right[nd]
            out[i] += value[nd]


def _ensemble_state(model):
    if model is None:
        return None
    if isinstance(model, _Additive):
        return {"type": "additive", "base": _ensemble_state(model.base), "residual": _ensemble_state(model.residual)}
    if isinstance(model, ExtraTreesRegressor):
        model = ArrayForest.from_trees(model.estimators_, model.n_features_in_)
    if isinstance(model, ArrayForest):
        return model.to_state()
    raise TypeError(f"cannot record a {type(model).__name__} as a policy ensemble")


def _ensemble_from_state(st):
    if st is None:
        return None
    kind = st.get("type") if isinstance(st, dict) else None
    if kind == "additive":
        return _Additive(_ensemble_from_state(st["base"]), _ensemble_from_state(st["residual"]))
    if kind == "trees":
        return ArrayForest.from_state(st)
    raise ValueError(f"unknown ensemble type {kind!r}")


def policy_state(model: FittedQIteration) -> dict:
    """A fitted FittedQIteration as plain values and arrays (its parameters, fitted attributes and ensembles)."""
    check_is_fitted(model, "estimator_")
    params = model.get_params(deep=False)
    if not (params["random_state"] is None or isinstance(params["random_state"], numbers.Integral)):
        params["random_state"] = None                  # a RandomState object: used up by the fit anyway
    fitted = {k: getattr(model, k) for k in _FITTED if hasattr(model, k)}
    return {"policy_schema": POLICY_SCHEMA, "params": params, "fitted": fitted,
            "estimator": _ensemble_state(model.estimator_),
            "measure_estimator": _ensemble_state(getattr(model, "measure_estimator_", None))}


def policy_from_state(st: dict) -> FittedQIteration:
    """The FittedQIteration of `policy_state` (its ensembles as ArrayForest; ValueError if malformed)."""
    try:
        if st.get("policy_schema") != POLICY_SCHEMA:
            raise ValueError(f"policy schema {st.get('policy_schema')!r}, this version reads {POLICY_SCHEMA}")
        params = dict(st["params"])
        known = FittedQIteration._get_param_names()
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise ValueError(f"unknown policy parameters {unknown}")
        model = FittedQIteration(**params)
        for k, v in st["fitted"].items():
            if k not in _FITTED:
                raise ValueError(f"unknown fitted attribute {k!r}")
            setattr(model, k, v)
        for k in ("actions_", "n_features_in_"):
            if k not in st["fitted"]:
                raise ValueError(f"fitted attribute {k!r} missing")
        model.estimator_ = _ensemble_from_state(st["estimator"])
        model.measure_estimator_ = _ensemble_from_state(st["measure_estimator"])
        if model.estimator_ is None:
            raise ValueError("no Q ensemble")
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"malformed policy ({type(e).__name__}: {e})") from None
    return model


def save_policy(path, model: FittedQIteration) -> None:
    """Write a fitted policy as a record file (dhn.records: JSON document + the trees' arrays in npz)."""
    from dhn.records import write_record
    write_record(path, policy_state(model), POLICY_KIND)


def load_policy(path) -> FittedQIteration:
    """The policy of `save_policy`; dhn.records.RecordError naming the file if it is damaged or not a policy."""
    from dhn.records import RecordError, read_record
    st = read_record(path, POLICY_KIND)
    try:
        return policy_from_state(st)
    except ValueError as e:
        raise RecordError(f"{path}: {e}") from None
