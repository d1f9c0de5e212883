"""The plant's array layouts: state, parameter, input and truth indices (`sitl.plant.dynamics` documents them and
re-exports every name). Plain integers, no kernels: the vehicle's and the simulator's configurations use them, and a
ground station that only reads a scenario never loads the compiler (`sitl.plant.geometry` holds the per-vehicle
helpers the kernels share)."""
from __future__ import annotations

MODEL_PAPER = 0
MODEL_RIGID = 1
MODELS = {"paper": MODEL_PAPER, "rigid-body": MODEL_RIGID}

NS_PAPER = 16
NS_RIGID = 17

# parameter indices
P_M, P_L, P_IXX, P_IYY, P_IZZ, P_JR, P_B, P_D, P_TC, P_G, P_KDRAG, P_OMAX, P_GROUND, P_ZCP = range(14)
# ground contact: stiffness (N/m) and damping (N s/m) per point, friction coefficient, slip speed (m/s) below which
# friction is linear, reach (m: no point is farther from the CG), then NC body points (x, y, z in m, FLU)
P_GK, P_GC, P_GMU, P_GVS, P_GREACH, P_GPTS = range(14, 20)
NC = 8  # four landing-gear feet, then the four arm tips (a vehicle that tipped over lies on its arms)
NP = P_GPTS + 3 * NC

# ground models (P[P_GROUND])
GROUND_NONE, GROUND_PAPER, GROUND_CONTACT = 0.0, 1.0, 2.0
GROUNDS = {"contact": GROUND_CONTACT, "paper": GROUND_PAPER, "none": GROUND_NONE}

# input indices
U_CMD, U_EFF, U_EFFD, U_FEXT, U_TEXT, U_WIND = 0, 4, 8, 12, 15, 18
NU = 21

# truth (observation) indices
T_POS, T_VEL, T_ETA, T_QUAT, T_RATES, T_ETAD, T_OMEGA, T_ACC, T_FDIST, T_TDIST = 0, 3, 6, 9, 13, 16, 19, 23, 26, 29
NT = 32


def state_size(model: int) -> int:
    """Length of one vehicle's state vector for `model`."""
    return NS_PAPER if model == MODEL_PAPER else NS_RIGID
