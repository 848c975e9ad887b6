"""imujoint: joint angles from two IMUs across an (approximate) hinge joint.

The shared core: the measurement interface (:class:`Recording`, :class:`Truth`,
:class:`Estimate`), quaternion math (:mod:`imujoint.quat`), heading offset and
joint-angle extraction (:mod:`imujoint.angles`), the orientation stage
(:func:`orient`) and file I/O (:mod:`imujoint.io`). It imports nothing else of
the project.
"""

from . import angles, io, plausibility, quat
from .orientation import orient
from .recording import Estimate, InputError, Recording, Truth

__all__ = ["Recording", "Truth", "Estimate", "InputError", "orient", "quat", "angles", "io", "plausibility"]
__version__ = "0.1.0"

