"""otta: the executable artifact of *Efficient Adaptation of RL Agents to Sudden Environmental Change*.

Importing the package registers the ``NovGrid/`` gymnasium ids (grid novelties) and the ``NovControl/`` ids
(dm_control physics novelties).
"""

from otta_lib.schedule import InjectionPoint, PhaseClock

__version__ = "0.1.0"

from otta_lib import novgrid  # noqa: E402,F401  (registers NovGrid/ ids)
from otta_lib import control  # noqa: E402,F401  (registers NovControl/ ids)

__all__ = ["InjectionPoint", "PhaseClock", "novgrid", "control", "__version__"]
