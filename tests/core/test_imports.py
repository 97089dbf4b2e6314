"""Imports flow one way: evu_programs -> signatures; envs never import the agent."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(folder: Path) -> dict[Path, set[str]]:
    found = {}
    for path in folder.rglob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
        found[path] = names
    return found


def test_signatures_import_nothing_of_ours():
    for path, names in _imports(ROOT / "signatures").items():
        assert not any(n.startswith("evu_programs") for n in names), path


def test_envs_never_import_the_agent():
    for path, names in _imports(ROOT / "evu_programs" / "envs").items():
        bad = [
            n
            for n in names
            if n.startswith(("evu_programs.program", "evu_programs.runs", "evu_programs.cli"))
        ]
        assert not bad, (path, bad)


def test_agent_never_imports_a_concrete_env():
    for path, names in _imports(ROOT / "evu_programs" / "program").items():
        concrete = [
            n
            for n in names
            if n.startswith("evu_programs.envs.") and n.split(".")[2] not in ("base", "registry")
        ]
        assert not concrete, (path, concrete)
