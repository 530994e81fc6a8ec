"""The simulator as a library: the one module of ``services/sim`` that other services may import.

Other services run the simulator in-process only to make training data (objects, hands and
descriptors), to render a scene they must see before a run (registration) or for the named
oracle harness; at run time they talk to ``veg sim`` over the bus. Everything they use of the
simulator is named here, so its internals can change without reaching into them.
"""

from __future__ import annotations

from services.sim.config import SceneConfig, SimConfig, SimServiceConfig, parse_overrides
from services.sim.node import SimNode, run_demonstration
from services.sim.objects import BLOCK_GEOMETRY
from services.sim.service import frame_message

__all__ = ["BLOCK_GEOMETRY", "SceneConfig", "SimConfig", "SimNode", "SimServiceConfig", "frame_message", "parse_overrides", "run_demonstration"]
