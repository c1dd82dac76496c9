"""demograsp: teach a robot grasping skills by watching a person through a stereo camera pair.

Reimplements "Learning of demonstrated grasping skills by stereoscopic tracking of human hand
configuration" (see docs/architecture.md for the stage map).
"""

from demograsp.errors import DemograspError

__version__ = "0.1.0"
__all__ = ["DemograspError", "__version__"]
