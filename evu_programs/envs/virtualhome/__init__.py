"""VirtualHome: the evolving-graph simulator and the 518 programs that `virtualhome-eval` ships.

Importing this package does not import `virtualhome_eval`; the simulator is loaded on first
use (`sim.load_sim`), and a missing install raises `MissingDependencyError` naming the command
that installs the extra.
"""

from __future__ import annotations

from evu_programs.envs.virtualhome.sim import INSTALL_HINT
from evu_programs.envs.virtualhome.spec import DEFAULT_MAX_STEPS, VirtualHomeSpec

SPEC = VirtualHomeSpec()

__all__ = ["SPEC", "VirtualHomeSpec", "DEFAULT_MAX_STEPS", "INSTALL_HINT"]
