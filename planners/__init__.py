"""Multi-agent coverage planners (the paper's Table I) behind one registry.

    from planners import make_planner, planner_names
    planner = make_planner("biased-ergodic", K=12, separation=False)

`make_planner` returns the whole pipeline the paper flies for that method (core method,
separation layer, flyOverBuildings or the avoidance guard); it implements
`urbansim.protocols.Planner`. See planners/README.md.
"""

from planners.base import (PLANNERS, AvoidanceConfig, FlyoverConfig, LayeredPlanner, PlannerConfig, PlannerEntry,
                           planner_names)
# registration order is the paper's Table I order
from planners import lawnmower as _lawnmower  # noqa: E402,F401
from planners import ergodic as _ergodic  # noqa: E402,F401
from planners import voronoi as _voronoi  # noqa: E402,F401
from planners import rectangular as _rectangular  # noqa: E402,F401
from planners.ergodic import AvoidingErgodicConfig, BiasedErgodicConfig, ErgodicConfig  # noqa: E402
from planners.lawnmower import LawnmowerConfig  # noqa: E402
from planners.rectangular import RectangularConfig  # noqa: E402
from planners.voronoi import VoronoiConfig  # noqa: E402
# a name is a built-in, package.module:Attribute, or an installed `urbansim.planners` entry point
from planners.plugins import PlannerContractError, known_names, make_planner, planner_config, resolve  # noqa: E402

__all__ = [
    "PLANNERS", "PlannerEntry", "PlannerConfig", "FlyoverConfig", "AvoidanceConfig", "LayeredPlanner",
    "make_planner", "planner_config", "planner_names", "known_names", "resolve", "PlannerContractError", "LawnmowerConfig", "ErgodicConfig", "BiasedErgodicConfig",
    "AvoidingErgodicConfig", "VoronoiConfig", "RectangularConfig",
]
