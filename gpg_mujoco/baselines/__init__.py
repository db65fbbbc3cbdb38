"""Non-learned baselines: the CAPT oracle and simple experts (numpy/scipy only)."""

from gpg_mujoco.baselines.capt import (
    SOLVERS,
    CAPTController,
    CAPTPlan,
    CAPTSeparationWarning,
    assign,
    check_separation,
    make_plan,
    plan_capt,
    register_solver,
    separation_ok,
)
from gpg_mujoco.baselines.experts import greedy_assignment, greedy_expert, hungarian_expert

__all__ = [
    "SOLVERS",
    "CAPTController",
    "CAPTPlan",
    "CAPTSeparationWarning",
    "assign",
    "check_separation",
    "greedy_assignment",
    "greedy_expert",
    "hungarian_expert",
    "make_plan",
    "plan_capt",
    "register_solver",
    "separation_ok",
]
