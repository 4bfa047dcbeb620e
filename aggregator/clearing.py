"""Market clearing: p* = argmin_p |sum_d b_d(p) - u_flow| over p in [0, 1], exact.

The aggregate bid is a non-increasing step function whose value changes only at the bids'
break priorities, so the search is over the intervals between consecutive breaks (clipped to
[0, 1]); p* is the left end of the best interval (0 or a break). Ties go to the lower priority
(more flow, the comfortable side).
"""
from __future__ import annotations

import numpy as np

from dhn.agents.bids import BidCurve, curves_to_events


def clear_events(base_flow: float, breaks: np.ndarray, drops: np.ndarray, target_flow: float) -> tuple[float, float]:
    """Clear an aggregate given as base flow and (break, drop) events. Returns (p*, flow at p*)."""
    breaks = np.asarray(breaks, dtype=float)
    drops = np.asarray(drops, dtype=float)
    below = breaks <= 0.0
    flow0 = base_flow - float(drops[below].sum())
    inside = (breaks > 0.0) & (breaks <= 1.0)
    b = breaks[inside]
    d = drops[inside]
    if b.size == 0:
        return 0.0, flow0
    order = np.argsort(b, kind="stable")
    b = b[order]
    d = d[order]
    # merge equal breaks: the aggregate on [b_i, b_{i+1}) has dropped by all breaks <= b_i
    uniq, first = np.unique(b, return_index=True)
    cum = np.cumsum(d)
    last = np.r_[first[1:], b.size] - 1
    levels = np.r_[flow0, flow0 - cum[last]]
    cands = np.r_[0.0, uniq]
    err = np.abs(levels - target_flow)
    i = int(np.argmin(err))  # first minimum: lowest priority
    return float(cands[i]), float(levels[i])


def clear_steps(corner: np.ndarray, flow_kg_s: np.ndarray, target_flow: float) -> tuple[float, float]:
    """Clear the paper's single-step TCL bids (corner priority, flow) without building curves."""
    return clear_events(float(np.sum(flow_kg_s)), np.asarray(corner, dtype=float), np.asarray(flow_kg_s, dtype=float),
                        target_flow)


def clear(curves: list[BidCurve], target_flow: float) -> tuple[float, float]:
    """Clear a list of general bid curves. Returns (p*, aggregate flow at p*)."""
    return clear_events(*curves_to_events(curves), target_flow)
