"""Constants shared by the Taichi kernels and the NumPy reference (no Taichi import).

Rejection reasons (first failing check, in the order of docs/model.md) and the column
layout of the packed kernel outputs.
"""

# The rejection reasons are the model's (adp_ti.model.reasons, which the model's metrics
# read too); named here for the kernels.
from ..model.reasons import (N_REASONS, R_BOUNDS, R_CLEARANCE, R_COLLISION, R_HAZARD,  # noqa: F401
                             R_LIFTOFF, R_OK, R_PITCH, R_ROLL, R_UNKNOWN, REASON_NAMES)
#: PO_REASON of a (parent, primitive) pair the parent's PI_SKIP mask excluded: not
#: evaluated (no reason; the reachability floods skip children they already hold).
R_SKIPPED = -1
#: Primitive tables up to this size can be masked (a float32 holds the bits exactly).
MAX_SKIP_PRIMITIVES = 24

# The cost order is fixed in adp_ti.model.costs (the one place); the kernels' column offset
# of each term, T_<NAME> (T_U, T_O, T_L, T_G, T_S, T_THETA, T_F, T_B), is generated from it.
from ..model.costs import COST_INDEX, COST_PARAM_SLOTS, N_COSTS  # noqa: E402  (no Taichi)

globals().update({f"T_{name.upper()}": i for name, i in COST_INDEX.items()})
T_TH = COST_INDEX["theta"]  # the steering-change column's short name

# Packed primitive output, (B, P, PRIM_OUT) float32.
PO_X, PO_Y, PO_YAW, PO_REASON, PO_FAIL_STEP, PO_PITCH, PO_ROLL, PO_CLEAR = range(8)
PO_TERMS = 8
PRIM_OUT = PO_TERMS + N_COSTS

# Packed parent input, (B, PARENT_IN) float32: x, y, yaw (map-local), gear, steer, pitch,
# roll, and the time direction: 0 = the primitive is driven from the parent, 1 = reverse
# time (the child is the pose *from which* the primitive, with the opposite gear, ends
# exactly at the parent: the goal-side search, see ``evaluate.func_evaluate_primitive``), and a
# skip mask (bit p set: primitive p is not evaluated, its reason is R_SKIPPED).
PI_X, PI_Y, PI_YAW, PI_GEAR, PI_STEER, PI_PITCH, PI_ROLL, PI_DIR, PI_SKIP = range(9)
PARENT_IN = 9

# Packed path-point output, (M, PATH_OUT) float32.
(
    QO_REASON,
    QO_PITCH,
    QO_ROLL,
    QO_F0,
    QO_F1,
    QO_F2,
    QO_F3,
    QO_CLEAR,
    QO_Z,
    QO_DIST,
) = range(10)
QO_TERMS = 10
PATH_OUT = QO_TERMS + N_COSTS

# Packed path-point input, (M, PATH_IN) float32: x, y, yaw, gear, steer, ds.
PATH_IN = 6

# The parameter table, one (N,) float32 array: N_PARAMS scalars, then the hazards
# (6 each) from K_OFF_HAZ and the primitives (steer, gear) from K_OFF_PRIM.  The
# underbody samples are a regular NU x NV grid u = U0 + i DU, v = V0 + j DV (the same
# points as Vehicle.underbody_samples).  The scalars: the terrain's and the vehicle's,
# then the cost block, then the sampling and the offsets.  Indices:
(
    K_RES,
    K_OX,
    K_OY,
    K_H,
    K_W,
    K_L,
    K_T,
    K_K,
    K_L0,
    K_S,
    K_ZM,
    K_E,
    K_CF,
    K_CR,
    K_HALFW,
    K_COLL_R,
    K_COLL_HW,
    K_MAXP,
    K_MAXR,
) = range(19)
# The cost block: one slot per cost parameter, in the order of the one table of them,
# adp_ti.model.costs.CostParams, whose fields name their slots (K_A, K_LB, K_SIGMA, ...:
# look a K_ name up there).  The Taichi evaluator uploads ``cost_param_values(params)``
# into ``K_COST_PARAMS``; the kernels read ``prm[K_...]``.
K_COST_PARAMS = slice(19, 19 + len(COST_PARAM_SLOTS))
_COST_SLOTS = {slot: K_COST_PARAMS.start + i for i, (_, slot) in enumerate(COST_PARAM_SLOTS)}
if len(_COST_SLOTS) < len(COST_PARAM_SLOTS) or set(_COST_SLOTS) & set(globals()):
    raise ImportError(f"CostParams names a kernel slot twice or one of layout's own: "
                      f"{[s for _, s in COST_PARAM_SLOTS]}")
globals().update(_COST_SLOTS)
(
    K_DS,
    K_NSUB,
    K_NUB,
    K_NHAZ,
    K_NPRIM,
    K_UB_NU,
    K_UB_NV,
    K_UB_U0,
    K_UB_DU,
    K_UB_V0,
    K_UB_DV,
    K_OFF_HAZ,
    K_OFF_PRIM,
    K_TSH,
    K_NTX,
    K_OFF_PAGE,
) = range(K_COST_PARAMS.stop, K_COST_PARAMS.stop + 16)
N_PARAMS = K_OFF_PAGE + 1
# K_TSH, K_NTX, K_OFF_PAGE: a paged terrain (``terr`` of shape (slots, N_LAYERS, T + 1,
# T + 1), tiles of T = 2**K_TSH cells) keeps its page table in ``tab`` from K_OFF_PAGE,
# one slot number per map tile, row-major with K_NTX tiles a row (physics.func_locate).
#: Every scalar slot's name in table order (the generated cost block included).
PARAM_NAMES = tuple(sorted((k for k, v in globals().items() if k.startswith("K_") and isinstance(v, int)),
                           key=lambda k: globals()[k]))
if [globals()[k] for k in PARAM_NAMES] != list(range(N_PARAMS)):  # a cost slot named like a tail one
    raise ImportError(f"the parameter table's slots overlap: {PARAM_NAMES}")

# Layers of the packed terrain array, (N_LAYERS, H, W) float32, or, paged, one
# (N_LAYERS, T + 1, T + 1) block a slot (adp_ti.evaluation.atlas).  L_GX, L_GY, L_RDEV
# describe, per cell, a local plane of the terrain and a bound on how far the terrain
# rises above it nearby (the conservative clearance fast path, see physics).
L_ELEV, L_BLOCKED, L_DIST, L_UNC, L_GX, L_GY, L_RDEV = range(7)
N_LAYERS = 7

# ---- child scoring (kernels/children.py) ---------------------------------------------------
# Slots of the per-query float64 parameter array ``hq`` of kernel_add_children: constants,
# the search's (inflation, generation, costs), the heuristic's (Reeds-Shepp table, cost
# map, lattice) and the closed set's bin grid.  Filled by adp_ti.search.fused (the
# heuristic's slots from its ``kernel_params()``).
(
    H_PI, H_TWO_PI, H_INF, H_EPS, H_GEN, H_RP, H_FWD, H_SKIP,
    H_GX, H_GY, H_GYAW, H_C, H_S, H_FAR, H_REACH, H_WL, H_SLACK, H_TURN, H_YAWTOL, H_HALF,
    H_INVRES, H_HH, H_WW, H_FULL, H_I0, H_I1, H_J0, H_J1, H_LEAVE, H_GRAD, H_ELL,
    H_SCX, H_SCY, H_GCX, H_GCY, H_CC, H_HC, H_WC, H_COFF,
    H_RSN, H_RSSIDE, H_RSINV, H_RSNYAW, H_RSYAWBIN, H_RSSLACK, H_NSHELL, H_FARNB, H_FAROFF,
    H_LAT, H_LOX, H_LOY, H_LBX0, H_LBY0, H_LCELL, H_LNX, H_LNY, H_LOFF, H_LNDIR,
    H_INVXY, H_NX, H_NY, H_NYAW, H_YAWSC, H_ZGX, H_ZGY, H_ZR2, H_ZINV, H_ZOX, H_ZOY,
    H_ZNX, H_ZNY, H_ZNYAW, H_ZYAWSC, H_ZBASE, H_DENSE, H_BASE, H_NCX, H_NYG,
) = range(78)
H_TIE = 78  # 1e-9: a child must beat its bin's best g by more than this
H_W = 80  # the eight cost weights
H_LANG = 88  # the lattice's 16 heading angles
# the lazy search's (kernel_lazy_children): the goal pose, its tolerances (squared
# distance, heading), the squared shot distance (0: no shots), the sure-bin margins (xy
# in bins, heading in bins) and the goal zone's squared radius with its margin
H_LGX, H_LGY, H_LGYAW, H_LTOL2, H_LTOLR, H_LSHOT2, H_LMXY, H_LMYAW, H_LZR2 = range(104, 113)
H_PSTEER = 120  # the primitives' steering angles (float64), P of them
# Slots of its int64 in/out array ``io``: the first new node id, the nodes made, the
# chunks allocated, the new node of least h, the launch's own rows; the lazy kernel's
# popped proxies, the goal node (-1: none), the node to shoot from (-1: none), the nodes
# that took a bin; and the rejection counts by reason from IO_REJ.
IO_N0, IO_M, IO_NCHUNK, IO_HMIN, IO_NB, IO_K, IO_GOAL, IO_SHOT, IO_NW = range(9)
IO_REJ = 12
# per-primitive constants of the lazy expansion (adp_ti.search.lazy.LazyExpander), the
# columns of ``pk``: sums of cos / sin (k dpsi), the step d ds, the turn n dpsi, the step
# cost's lower bound without the steering change, the reverse penalty's factor
PK_SC, PK_SS, PK_STEP, PK_TURN, PK_BASE, PK_RP = range(6)
