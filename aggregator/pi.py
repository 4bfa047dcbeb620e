"""PI tracking: turns the CHP thermal-power setpoint (kW) into the flow target u_flow (kg/s).

u = u_ff + Kp e + Ki integral(e), e = setpoint - measured CHP power, with the feedforward
u_ff = setpoint / (c_p (T_supply - T_return)) from the measured temperature difference, and
conditional integration (anti-windup) while the output is saturated.
"""
from __future__ import annotations

from dataclasses import dataclass

from dhn.physics import WATER_CP_J_KG_K


@dataclass
class PIController:
    kp_kg_s_per_kw: float = 0.0
    ki_kg_s_per_kw_s: float = 0.00002
    dt_s: float = 60.0
    max_flow_kg_s: float = 30.0
    integral_kw_s: float = 0.0

    def update(self, setpoint_kw: float, measured_kw: float, delta_t_k: float,
               available_flow_kg_s: float | None = None) -> float:
        """One dispatch interval: the flow target, kg/s, in [0, min(max_flow_kg_s, available flow)].

        The integrator stops while the output is clipped in the direction of the error, so an
        unreachable setpoint (every bid already served, or none left) does not wind it up.
        """
        hi = self.max_flow_kg_s if available_flow_kg_s is None else min(self.max_flow_kg_s, available_flow_kg_s)
        e = setpoint_kw - measured_kw
        ff = setpoint_kw * 1000.0 / (WATER_CP_J_KG_K * max(delta_t_k, 5.0))
        u = ff + self.kp_kg_s_per_kw * e + self.ki_kg_s_per_kw_s * (self.integral_kw_s + e * self.dt_s)
        if not ((u >= hi and e > 0.0) or (u <= 0.0 and e < 0.0)):
            self.integral_kw_s += e * self.dt_s
        return min(max(u, 0.0), hi)

    def reset(self) -> None:
        self.integral_kw_s = 0.0
