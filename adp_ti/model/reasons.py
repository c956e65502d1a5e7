"""Why a pose is rejected: the vehicle model's checks, numbered in the order they run
(the first failing one is the reason; docs/model.md).

The model's own module, so that the model (path metrics, the rejection map) and the
kernels (``kernels/layout.py`` re-exports these numbers) share them and the model imports
nothing of the kernels.
"""

R_OK = 0
R_BOUNDS = 1
R_COLLISION = 2
R_UNKNOWN = 3
R_LIFTOFF = 4
R_PITCH = 5
R_ROLL = 6
R_CLEARANCE = 7
R_HAZARD = 8
#: The reasons' names, by number.
REASON_NAMES = (
    "ok",
    "bounds",
    "collision",
    "unknown_terrain",
    "lift_off",
    "pitch",
    "roll",
    "clearance",
    "hazard",
)
N_REASONS = len(REASON_NAMES)
