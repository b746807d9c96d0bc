"""Which cells a path may enter (thesis 4.3.5): the codes the A* kernel searches over and the
smoothing checks a smoothed path against.
"""

import numpy as np

from hexdrake.mapping.layers import CellClass

# Codes of the enterable mask handed to the kernel.
BLOCKED = 0  # UNTRAVERSABLE, GROWN, or UNKNOWN while the robot is on known ground
KNOWN = 1  # TRAVERSABLE or FRONTIER: always enterable
UNKNOWN_OK = 2  # UNKNOWN while the robot's own cell is unknown: enterable from unknown only


def enterable_codes(cell_class: np.ndarray, start_ij) -> np.ndarray:
    """(I, J) uint8 of BLOCKED / KNOWN / UNKNOWN_OK for a search that starts at start_ij.

    UNKNOWN cells are enterable only when the start cell is UNKNOWN, and only from another
    UNKNOWN cell (the kernel enforces that), so a path never re-enters unknown space once it
    has left it (4.3.5).
    """
    cls = np.asarray(cell_class)
    codes = np.ascontiguousarray(
        (cls == CellClass.TRAVERSABLE) | (cls == CellClass.FRONTIER), dtype=np.uint8
    )
    i, j = int(start_ij[0]), int(start_ij[1])
    if cls[i, j] == CellClass.UNKNOWN:
        codes[cls == CellClass.UNKNOWN] = UNKNOWN_OK
    return codes
