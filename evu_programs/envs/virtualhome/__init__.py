"""VirtualHome: the evolving-graph simulator and the 518 programs that `virtualhome-eval` ships.

Importing this package does not import `virtualhome_eval`; the simulator is loaded on first
use (`sim.load_sim`), and a missing install raises `MissingDependencyError` naming the command
that installs the extra. Success is scored by the benchmark's annotated goals by default; the env
option `goals="derived"` scores by conditions derived from each program's final graph instead.
"""

from __future__ import annotations

from evu_programs.envs.virtualhome.sim import INSTALL_HINT
from evu_programs.envs.virtualhome.spec import DEFAULT_GOALS, DEFAULT_MAX_STEPS, GOAL_SOURCES, VirtualHomeSpec

SPEC = VirtualHomeSpec()

__all__ = ["SPEC", "VirtualHomeSpec", "DEFAULT_MAX_STEPS", "GOAL_SOURCES", "DEFAULT_GOALS", "INSTALL_HINT"]
