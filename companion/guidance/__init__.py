"""Pure numpy guidance core: Lyapunov standoff field + potential-flow obstacle sources + phase
keeping, batched over vehicles. No I/O, no asyncio, no clock; imports nothing of the project
outside this package.
"""

from companion.guidance.obstacles import Obstacle, ObstacleInfluence, ObstacleSet
from companion.guidance.params import (
    COMPANION_20HZ,
    PAPER,
    PRESETS,
    GuidanceParams,
    SeparationParams,
)
from companion.guidance.step import (
    GuidanceCommands,
    GuidanceInputs,
    GuidanceState,
    guidance_step,
)

__all__ = [
    "COMPANION_20HZ",
    "PAPER",
    "PRESETS",
    "GuidanceCommands",
    "GuidanceInputs",
    "GuidanceParams",
    "GuidanceState",
    "Obstacle",
    "ObstacleInfluence",
    "ObstacleSet",
    "SeparationParams",
    "guidance_step",
]
