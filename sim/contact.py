"""How a foot stands on the floor: flat, on its heel, on its toe, or in the air.

The one rule, used for every step of a run, for the events and for a live readout. It
reads what a contact sensor on the sole gives: how many contact points there are and where
the centre of pressure is, forward of the ankle (the ankle is at mid-foot). A box sole on a
flat floor touches at its four corners; when it rocks, only the two corners at one end (or
the one edge) still touch:

- ``air``: no contact point;
- ``flat``: 3 or more contact points, or a CoP within a quarter foot of the ankle (1-2
  points there are the corners of one side edge: the body has rolled sideways, but the
  foot is still flat front to back);
- ``toe`` / ``heel``: 1-2 contact points and the CoP more than a quarter foot in front of
  / behind the ankle (only the toe / heel corners touch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, overload

if TYPE_CHECKING:
    import numpy as np

CONTACT_STATES = ("flat", "heel", "toe", "air")  # names of the codes 0..3
FLAT, HEEL, TOE, AIR = range(4)
EDGE_FRACTION = 0.25  # of the foot length: a CoP further from the ankle than this is at an end


@overload
def contact_code(found: float, cop: float, foot_length: float) -> int: ...
@overload
def contact_code(found: np.ndarray, cop: np.ndarray, foot_length: float) -> np.ndarray: ...
def contact_code(found: Any, cop: Any, foot_length: float) -> Any:
    """The contact state code (index into ``CONTACT_STATES``) of a foot.

    ``found`` is the number of contact points, ``cop`` the CoP forward of the ankle (m;
    anything, even NaN, when ``found`` is 0), ``foot_length`` in m. Works on Python
    numbers (returns an int) and elementwise on numpy arrays of one shape (an int array),
    with the same arithmetic, so the live readout and whole runs cannot disagree.
    """
    air = found == 0
    flat = (found >= 3) | (abs(cop) < EDGE_FRACTION * foot_length)
    toe = cop > 0
    # air -> 3; else flat -> 0; else heel 1 or toe 2 (NaN CoPs only ever meet air)
    return AIR * air + (1 - air) * (1 - flat) * (HEEL + toe)
