"""Gymnasium environments of the district-heating cluster (see docs/GYM.md).

Importing this package registers:
  "dhn/Arbitrage-v0"    one step = one quarter-hour, reward = -arbitrage cost (EUR)
  "dhn/PeakShaving-v0"  one step = one day at a constant power, reward = -the day's peak (kW)
"""
from __future__ import annotations

import gymnasium

from dhn.gym.env import DhnArbitrageEnv, DhnPeakShavingEnv

__all__ = ["DhnArbitrageEnv", "DhnPeakShavingEnv"]

for _id, _entry in (("dhn/Arbitrage-v0", "dhn.gym.env:DhnArbitrageEnv"),
                    ("dhn/PeakShaving-v0", "dhn.gym.env:DhnPeakShavingEnv")):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry, nondeterministic=False)
