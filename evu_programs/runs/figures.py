"""matplotlib as the project's figures use it: the file-only backend, one error line when the
`plots` extra is missing, and writing a figure to a path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from evu_programs.errors import MissingDependencyError

__all__ = ["pyplot", "save"]


def pyplot() -> Any:
    """`matplotlib.pyplot` on the Agg backend (files only, no display)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise MissingDependencyError(f'plots need matplotlib: pip install -e ".[plots]" ({exc})') from None
    return plt


def save(fig: Any, path: str | Path, dpi: int) -> Path:
    """Write `fig` to `path` (its folder made if needed), close it, and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path
