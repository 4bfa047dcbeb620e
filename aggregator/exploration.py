"""Exploration schedule for the fitted-Q-iteration controller.

The paper (Section "Step 2: Batch Reinforcement Learning") selects the cluster
action with a Boltzmann distribution over the Q-values whose temperature
``tau_D`` is lowered every day along a harmonic sequence, ``tau -> 0`` being
the greedy policy.  Two remarks on how this module implements it:

* **Sign.**  The paper writes ``P(u|x) ∝ exp(Q(x,u)/tau)``, but its Q is a
  *cost*-to-go that is minimised (the greedy action is ``argmin_u Q``).  We use
  ``P(u|x) ∝ exp(-(Q(x,u) - min_u' Q(x,u')) / tau)`` so that cheaper actions
  are more likely and ``tau -> 0`` is the greedy (argmin) policy.  Subtracting
  the minimum changes nothing mathematically and keeps ``exp`` from
  overflowing.

* **Units of tau.**  Q is in euro (cost-to-go until the end of the day), and
  its scale depends on the season, the price level and the cluster size, so a
  fixed absolute temperature would mean a lot of exploration on one day and
  none on another.  We therefore express the temperature *relative to the
  typical spread of Q across actions*: ``tau_abs = tau_rel * spread`` where
  ``spread`` is the median over states of ``max_u Q(x,u) - min_u Q(x,u)``
  (:func:`q_spread`; :class:`aggregator.fqi.FittedQIteration` stores it after
  each fit as ``q_spread_``).  ``tau0`` is thus unit-free: with ``tau_rel = 1``
  an action that is one typical spread more expensive than the best one is
  ``e`` times less likely than the best action; with ``tau_rel = 0.1`` it is
  ``e**10 ≈ 22000`` times less likely (practically greedy).
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = [
    "harmonic_temperature",
    "q_spread",
    "absolute_temperature",
    "boltzmann_probabilities",
]


def harmonic_temperature(day: int, tau0: float) -> float:
    """Harmonic temperature schedule ``tau0 / (day + 1)``, ``day`` being 0-based.

    Day 0 uses ``tau0``, day 1 ``tau0/2``, day 9 ``tau0/10`` ...  ``tau0`` may be
    expressed relative to the Q spread (see the module docstring and
    :func:`absolute_temperature`).
    """
    if isinstance(day, bool) or not isinstance(day, numbers.Integral):
        if isinstance(day, numbers.Real) and float(day).is_integer():
            day = int(day)
        else:
            raise ValueError(f"day must be a non-negative integer, got {day!r}")
    if day < 0:
        raise ValueError(f"day must be a non-negative integer (0-based), got {day}")
    tau0 = float(tau0)
    if not np.isfinite(tau0) or tau0 < 0:
        raise ValueError(f"tau0 must be a finite number >= 0, got {tau0}")
    return tau0 / (day + 1)


def q_spread(q_values) -> float:
    """Typical spread of Q across actions: median over rows of ``max - min``.

    ``q_values`` is an ``(m, n_actions)`` array (e.g. ``model.q_values(X)``).
    Returns 0.0 for an empty array or a single action.  The median (rather than
    the mean) keeps a few states with extreme Q differences - e.g. states where
    one action violates comfort and triggers an expensive backup - from
    dominating the scale.
    """
    q = np.asarray(q_values, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2:
        raise ValueError(f"q_values must be 2-D (m, n_actions), got shape {q.shape}")
    if q.size == 0 or q.shape[1] < 2:
        return 0.0
    return float(np.median(q.max(axis=1) - q.min(axis=1)))


def absolute_temperature(tau_rel: float, spread: float) -> float:
    """Convert a unit-free temperature into Q units: ``tau_rel * spread``.

    If the spread is zero (all actions look equally good, e.g. an untrained or
    degenerate model), a relative temperature > 0 is mapped to ``inf``, i.e.
    uniform exploration, which is the right thing to do when Q carries no
    information; ``tau_rel <= 0`` always means greedy (returns 0.0).
    """
    tau_rel = float(tau_rel)
    spread = float(spread)
    if tau_rel <= 0:
        return 0.0
    if not np.isfinite(spread) or spread < 0:
        raise ValueError(f"spread must be a finite number >= 0, got {spread}")
    if spread == 0.0:
        return float("inf")
    return tau_rel * spread


def boltzmann_probabilities(q_values, tau: float) -> np.ndarray:
    """Soft-min probabilities ``P(u|x) ∝ exp(-(Q(x,u) - min_u Q(x,u)) / tau)``.

    ``q_values`` is ``(m, n_actions)``; returns an array of the same shape whose
    rows sum to 1.  ``tau <= 0`` gives the greedy distribution (all mass on the
    lowest-index minimiser); ``tau = inf`` gives the uniform distribution.
    """
    q = np.asarray(q_values, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"q_values must be 2-D (m, n_actions), got shape {q.shape}")
    tau = float(tau)
    if np.isnan(tau):
        raise ValueError("tau must not be NaN")
    m, n = q.shape
    p = np.zeros((m, n))
    if n == 0:
        raise ValueError("q_values has no action column")
    if tau <= 0:
        p[np.arange(m), np.argmin(q, axis=1)] = 1.0
        return p
    if np.isinf(tau):
        p[:] = 1.0 / n
        return p
    d = q - q.min(axis=1, keepdims=True)
    w = np.exp(-d / tau)
    return w / w.sum(axis=1, keepdims=True)
