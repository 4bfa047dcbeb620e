"""Physical constants shared by the plant, the agents and the aggregator (SI units)."""

WATER_CP_J_KG_K: float = 4180.0
"""Specific heat of water, J/(kg K), taken constant over 10..90 C."""

WATER_DENSITY_KG_M3: float = 985.0
"""Density of water at about 55 C, kg/m3."""

WATER_KIN_VISCOSITY_M2_S: float = 5.0e-7
"""Kinematic viscosity of water at about 55 C, m2/s."""

COMFORT_MIN_C: float = 19.5
COMFORT_MAX_C: float = 20.5
"""The comfort band of every building's air temperature (the paper's 19.5..20.5 C)."""

DESIGN_INDOOR_C: float = 20.0
DESIGN_OUTDOOR_C: float = -8.0
"""Design conditions of the heat load: 20 C inside at -8 C outside."""
