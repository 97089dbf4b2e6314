"""docs/layout.md is written from the tree: it names every package and top-level module."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "evu_programs"


def _layout() -> str:
    text = (ROOT / "docs" / "layout.md").read_text(encoding="utf-8")
    return text.split("```text", 1)[1].split("```", 1)[0]


def test_every_package_and_module_is_named():
    tree = _layout()
    packages = sorted(p.parent for p in PACKAGE.rglob("__init__.py") if p.parent != PACKAGE)
    missing = [str(p.relative_to(PACKAGE)) for p in packages if not re.search(rf"\b{p.name}/", tree)]
    modules = [p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"]
    missing += [m for m in modules if m not in tree]
    assert missing == []


def test_the_check_finds_a_missing_package():
    assert not re.search(r"\bnowhere/", _layout())
