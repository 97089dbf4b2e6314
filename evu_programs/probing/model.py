"""Choosing the probing LM: the model a run was played with, unless the user names another."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import dspy

from evu_programs.errors import EvuError
from evu_programs.lm.configure import make_lm
from evu_programs.runs.store import load_manifest

__all__ = ["probe_lm", "run_model"]


def run_model(run_dir: Path) -> str | None:
    """The model string recorded in a run's manifest, as `--model` would spell it."""
    manifest = load_manifest(Path(run_dir))
    if manifest is None:
        return None
    return manifest.model  # the model as chosen (`local:gemma3-270m`), not the served string


def probe_lm(run_dirs: Sequence[Path], model: str | None = None) -> dspy.BaseLM:
    """A `dspy.LM` for probing: `model`, else the runs' own model (they must agree)."""
    if model is None:
        models = {m for m in (run_model(Path(d)) for d in run_dirs) if m}
        if len(models) > 1:
            raise EvuError(
                f"the runs used different models ({', '.join(sorted(models))}); pick one with --model"
            )
        model = next(iter(models), "local")
    return make_lm(model, max_tokens=256)
