"""SFT export of run directories (TRL, LLaMA-Factory, verl) and expert annotation.

import evu_programs as evu
evu.export(["runs/a", "runs/b"], "messages", out="data/sft.jsonl", only_success=True)
evu.annotate("react+evu", env="scienceworld", split="train", limit=20, out="runs/annotated")

The names load on first use: `import evu_programs` imports this package (see its docstring), and
it must stay cheap. No public name here is also a submodule's name, so loading a submodule never
binds over one of them.
"""

from typing import TYPE_CHECKING

from evu_programs.util.lazy import lazy_attributes

#: Where each public name lives.
_HOMES = {
    "CARD_SUFFIX": "evu_programs.export.card",
    "card_path": "evu_programs.export.card",
    "ExportResult": "evu_programs.export.api",
    "export": "evu_programs.export.api",
    "FORMATS": "evu_programs.export.formats",
    "Format": "evu_programs.export.formats",
    "get_format": "evu_programs.export.formats",
    "DROP_REASONS": "evu_programs.export.samples",
    "Sample": "evu_programs.export.samples",
    "Selection": "evu_programs.export.samples",
    "select_samples": "evu_programs.export.samples",
}

__all__ = list(_HOMES)


__getattr__, __dir__ = lazy_attributes(__name__, _HOMES, __all__)


if TYPE_CHECKING:  # the same names for type checkers and IDEs (tests/test_facades.py compares them)
    from evu_programs.export.api import ExportResult as ExportResult
    from evu_programs.export.api import export as export
    from evu_programs.export.card import CARD_SUFFIX as CARD_SUFFIX
    from evu_programs.export.card import card_path as card_path
    from evu_programs.export.formats import FORMATS as FORMATS
    from evu_programs.export.formats import Format as Format
    from evu_programs.export.formats import get_format as get_format
    from evu_programs.export.samples import DROP_REASONS as DROP_REASONS
    from evu_programs.export.samples import Sample as Sample
    from evu_programs.export.samples import Selection as Selection
    from evu_programs.export.samples import select_samples as select_samples
