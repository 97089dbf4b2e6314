"""`benchmarks/grpo_alfworld.py --data DIR` uses the games already in DIR: with its default
counts it once generated 17 train and 2 unseen games into the SFT comparison's folder, replacing
that comparison's 60 and 20."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _script():
    """The script as a module; what its import sets (environment defaults, sys.path) is undone,
    so no later test runs under them."""
    environ, path = dict(os.environ), list(sys.path)
    script = ROOT / "benchmarks" / "grpo_alfworld.py"
    spec = importlib.util.spec_from_file_location("grpo_alfworld_bench", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    finally:
        os.environ.clear()
        os.environ.update(environ)
        sys.path[:] = path
    return module


def test_a_given_data_folder_keeps_its_games(tmp_path: Path) -> None:
    from evu_programs.envs.alfworld.layout import JSON_DIR

    bench = _script()
    kinds = ["pick_and_place_simple"]
    assert bench._games(tmp_path, 2, "unseen", 2, kinds) == 2  # a fresh folder: made
    games = sorted((tmp_path / JSON_DIR / "valid_unseen").rglob("game.tw-pddl"))
    before = {p: p.read_bytes() for p in games}
    assert len(before) == 2
    assert bench._games(tmp_path, 1, "unseen", 2, kinds, keep=True) == 2  # other counts: kept
    assert {p: p.read_bytes() for p in games} == before
    assert sorted((tmp_path / JSON_DIR / "valid_unseen").rglob("game.tw-pddl")) == games
    assert bench._games(tmp_path, 1, "unseen", 2, kinds) == 1  # its own folder: remade
