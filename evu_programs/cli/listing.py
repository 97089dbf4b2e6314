"""`evu variants` and `evu envs`."""

from __future__ import annotations

__all__ = ["variants_command", "envs_command"]


def variants_command() -> None:
    """List every variant name: the paper's grid (and registered ones), then the variants
    outside it (the MEM1 baseline, the SFT comparison's controls)."""
    from evu_programs.program.variants import controls, variants

    print("\n".join([*variants(), *controls()]))


def envs_command() -> None:
    """List the environments."""
    from evu_programs.envs.registry import env_names, get_spec

    for name in env_names():
        try:
            print(f"{name}\t{get_spec(name).description}")
        except ImportError as exc:  # an env module that cannot load here
            print(f"{name}\t(unavailable: {exc})")
