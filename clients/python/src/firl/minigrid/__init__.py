"""firl's OpenDoors task on the real Farama Minigrid (needs the `minigrid` package:
pip install './clients/python[minigrid]'), its scripted demonstrator, and what a Minigrid
client sends the service.

Importing it registers the gymnasium id "firl/OpenDoors-v0" (kwargs: order, size,
distractors, see_through_walls).
"""

import gymnasium

from .env import COLORS, FEATURE_NAMES, OpenDoorsEnv, max_steps
from .memory import IMAGE_LEN, MemoryRecord, MinigridObservation, image, minimal
from .planner import Demonstrator, plan, solvable

ENV_ID = "firl/OpenDoors-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="firl.minigrid.env:OpenDoorsEnv")

__all__ = [
    "COLORS",
    "ENV_ID",
    "FEATURE_NAMES",
    "IMAGE_LEN",
    "Demonstrator",
    "MemoryRecord",
    "MinigridObservation",
    "OpenDoorsEnv",
    "image",
    "max_steps",
    "minimal",
    "plan",
    "solvable",
]
