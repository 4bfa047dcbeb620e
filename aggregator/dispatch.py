"""Real-time dispatch (step 3): PI tracking of the CHP setpoint, then market clearing.

The tracked quantity is the quarter-hour's energy: at dispatch interval i of n the PI follows the
power that would still bring the quarter's mean onto the setpoint, (n sp - sum of the powers so
far) / (n - i), so an early shortfall is made up later in the same quarter.
"""
from __future__ import annotations

import numpy as np

from dhn.agents.bids import BidCurve
from dhn.aggregator.clearing import clear, clear_steps
from dhn.aggregator.pi import PIController
from dhn.clock import QUARTER_S


class Dispatcher:
    """Every dispatch interval: u_flow = PI(target power, measured CHP power), then p* = clearing(bids, u_flow)."""

    def __init__(self, dt_s: float, max_flow_kg_s: float, intervals_per_quarter: int | None = None,
                 energy_tracking: bool = True, reset_integral: bool = True):
        self.pi = PIController(dt_s=dt_s, max_flow_kg_s=max_flow_kg_s)
        self.n = intervals_per_quarter or int(round(QUARTER_S / dt_s))
        self.energy_tracking = energy_tracking
        self.reset_integral = reset_integral
        self.last_priority = 0.0
        self.last_flow_target = 0.0
        self._i = 0
        self._sum_kw = 0.0
        self._setpoint = None

    def _target_kw(self, setpoint_kw: float, measured_kw: float) -> float:
        if setpoint_kw != self._setpoint or self._i >= self.n:
            self._setpoint = setpoint_kw
            self._i = 0
            self._sum_kw = 0.0
        elif self._i > 0:
            self._sum_kw += measured_kw
        target = setpoint_kw
        if self.energy_tracking and self._i > 0:
            target = (self.n * setpoint_kw - self._sum_kw) / (self.n - self._i)
            target = min(max(target, 0.0), 2.0 * max(setpoint_kw, 1.0))
        self._i += 1
        return target

    def begin_quarter(self) -> None:
        """A new quarter-hour starts: the energy account and the PI's integral restart (the
        feedforward carries the new setpoint; the integral only corrects within the quarter)."""
        self._setpoint = None
        if self.reset_integral:
            self.pi.reset()

    def dispatch(self, setpoint_kw: float, measured_kw: float, delta_t_k: float,
                 corner: np.ndarray, flow_kg_s: np.ndarray) -> float:
        """The cleared priority for these single-step bids (corner priority, expected flow)."""
        target = self._target_kw(setpoint_kw, measured_kw)
        u = self.pi.update(target, measured_kw, delta_t_k, available_flow_kg_s=float(np.sum(flow_kg_s)))
        p, _ = clear_steps(corner, flow_kg_s, u)
        self.last_priority = p
        self.last_flow_target = u
        return p

    def dispatch_curve(self, setpoint_kw: float, measured_kw: float, delta_t_k: float, curve: BidCurve) -> float:
        """The cleared priority for one aggregate curve (the concentrators' sum; hierarchical aggregation)."""
        target = self._target_kw(setpoint_kw, measured_kw)
        u = self.pi.update(target, measured_kw, delta_t_k, available_flow_kg_s=float(curve.levels[0]))
        p, _ = clear([curve], u)
        self.last_priority = p
        self.last_flow_target = u
        return p
