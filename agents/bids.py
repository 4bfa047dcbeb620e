"""Bid curves: flow demanded (kg/s) against priority p in [0, 1], monotone non-increasing steps.

A curve is `breaks` (ascending priorities) and `levels` (len(breaks) + 1, non-increasing):
flow(p) = levels[j] with j the number of breaks <= p. A TCL's bid (the paper's eq.) is
b(p) = L_d (1 - H(p - p_c)) with H(0) = 1: breaks = [p_c], levels = [L_d, 0].
Other kinds of device can join with any monotone curve.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BidCurve:
    breaks: tuple[float, ...]
    levels: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.breaks) + 1:
            raise ValueError("BidCurve: levels must have one more entry than breaks")
        if any(b2 < b1 for b1, b2 in zip(self.breaks, self.breaks[1:])):
            raise ValueError("BidCurve: breaks must be ascending")
        if any(l2 > l1 for l1, l2 in zip(self.levels, self.levels[1:])) or self.levels[-1] < 0:
            raise ValueError("BidCurve: levels must be non-increasing and non-negative")

    def flow(self, priority: float) -> float:
        """Flow demanded at this priority, kg/s."""
        j = int(np.searchsorted(np.asarray(self.breaks), priority, side="right")) if self.breaks else 0
        return float(self.levels[j])

    @classmethod
    def step(cls, corner_priority: float, flow_kg_s: float) -> BidCurve:
        """The TCL bid: flow_kg_s below the corner priority, nothing at and above it."""
        return cls((float(corner_priority),), (float(flow_kg_s), 0.0))


def curves_to_events(curves: list[BidCurve]) -> tuple[float, np.ndarray, np.ndarray]:
    """Aggregate as (flow at p -> -inf, break priorities, flow drop at each break)."""
    base = float(sum(c.levels[0] for c in curves))
    br = [b for c in curves for b in c.breaks]
    dr = [c.levels[j] - c.levels[j + 1] for c in curves for j in range(len(c.breaks))]
    return base, np.asarray(br, dtype=float), np.asarray(dr, dtype=float)
