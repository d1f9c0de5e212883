"""The catalog of control laws and profiles: the names users type and what each law is made of.

Pure Python (no numpy, no numba): the command line reads its choices from here without loading the kernels.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Law:
    """What a control law is made of: its sliding surface and whether the L1 adaptation augments it."""
    name: str
    terminal_surface: bool  # True: the nonsingular fast terminal surface (NFTSTC); False: the linear one (STC)
    l1_adaptive: bool       # True: the L1 adaptive element adds u_L1 to the super-twisting command


LAWS = {law.name: law for law in (
    Law("stc", terminal_surface=False, l1_adaptive=False),
    Law("nftstc", terminal_surface=True, l1_adaptive=False),
    Law("l1-stc", terminal_surface=False, l1_adaptive=True),
    Law("l1-nftstc", terminal_surface=True, l1_adaptive=True),
)}
CONTROLLERS = tuple(LAWS)
PROFILES = ("paper", "robust")
