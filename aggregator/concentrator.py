"""Hierarchical bid aggregation: a concentrator (one per street or feeder) sums its agents' bid
curves into one curve and forwards it; the aggregator clears over the concentrated curves.

Bid curves add up exactly (monotone step functions), so clearing the sums gives the same cleared
priority as clearing every bid (the same breaks, the same levels between them).
"""
from __future__ import annotations

import numpy as np

from dhn.agents.bids import BidCurve, curves_to_events


def concentrate(curves: list[BidCurve]) -> BidCurve:
    """The sum of these bid curves as one curve (breaks merged; priorities outside [0, 1] kept)."""
    if not curves:
        return BidCurve((), (0.0,))
    return concentrate_events(*curves_to_events(curves))


def concentrate_steps(corner: np.ndarray, flow_kg_s: np.ndarray) -> BidCurve:
    """The sum of single-step TCL bids (corner priority, flow) as one curve."""
    return concentrate_events(float(np.sum(flow_kg_s)), np.asarray(corner, float), np.asarray(flow_kg_s, float))


def concentrate_events(base: float, breaks: np.ndarray, drops: np.ndarray) -> BidCurve:
    """One curve from a base flow and (break, drop) events."""
    if breaks.size == 0:
        return BidCurve((), (base,))
    uniq, inv = np.unique(breaks, return_inverse=True)
    d = np.zeros(uniq.size)
    np.add.at(d, inv, drops)
    levels = base - np.cumsum(d)
    levels = np.maximum(levels, 0.0)  # round-off below zero at the last break
    return BidCurve(tuple(uniq.tolist()), (base, *levels.tolist()))
