"""Every export format round-trips through `datasets`, with prompts byte-identical to the trace."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import evu_programs as evu
from evu_programs.export import FORMATS


@pytest.fixture(autouse=True)
def _offline_hub(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tokenizers load from local folders only, for these tests alone (not the whole run)."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


datasets = pytest.importorskip("datasets")

SUFFIX = {"messages": ".jsonl", "prompt-completion": ".jsonl", "sharegpt": ".json", "verl": ".parquet"}


def _load(path: Path):
    builder = "parquet" if path.suffix == ".parquet" else "json"
    return datasets.load_dataset(builder, data_files=str(path), split="train")


def _conversation(fmt: str, row: dict) -> list[dict]:
    """A row as role/content messages, whatever the format."""
    if fmt in ("messages", "verl"):
        return row["messages"]
    if fmt == "prompt-completion":
        return row["prompt"] + row["completion"]
    roles = {"human": "user", "gpt": "assistant"}
    system = [{"role": "system", "content": row["system"]}] if row["system"] else []
    return system + [{"role": roles[t["from"]], "content": t["value"]} for t in row["conversations"]]


def _card_count(card: str, name: str) -> int:
    return int(re.search(rf"^- {name}: (\d+)$", card, re.M).group(1))


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_format_round_trips_byte_identical(fmt, sw_run, tmp_path, read_calls):
    out = tmp_path / f"data{SUFFIX[fmt]}"
    result = evu.export(sw_run, fmt, out=out)
    calls = read_calls(sw_run)
    rows = list(_load(out))
    assert len(rows) == result.samples == len(calls) > 0
    for row, call in zip(rows, calls, strict=True):
        conversation = _conversation(fmt, row)
        roles = [m["role"] for m in conversation]
        assert roles[0] == "system" and roles[-1] == "assistant"
        pairs = zip(roles[1:], roles[2:], strict=False)
        assert all(a != b for a, b in pairs), roles  # user and assistant alternate
        assert conversation[:-1] == call["messages"]  # system and user content, byte for byte
        assert conversation[-1]["content"] == call["completion"]
    assert result.card == out.with_name(f"data{SUFFIX[fmt].removesuffix(out.suffix)}.card.md")
    card = result.card.read_text()
    assert card.startswith("---\nconfigs:\n- config_name: default\n") and f"data_files: {out.name}" in card
    assert _card_count(card, "samples") == len(rows) and f"`{fmt}`" in card
    assert "react+evu" in card and "scienceworld" in card and "scripted/gold" in card


def test_prompt_completion_splits_at_the_target(sw_run, tmp_path):
    out = evu.export(sw_run, "prompt-completion", out=tmp_path / "pc.jsonl").path
    row = json.loads(out.read_text().splitlines()[0])
    assert [m["role"] for m in row["prompt"]] == ["system", "user"]
    assert [m["role"] for m in row["completion"]] == ["assistant"]
    assert row["completion"][0]["content"].splitlines()[-1].startswith("Action: ")


def test_sharegpt_has_a_ready_dataset_info_entry(sw_run, tmp_path):
    out = evu.export(sw_run, "sharegpt", out=tmp_path / "evu_sft.json").path
    info = json.loads((tmp_path / "dataset_info.json").read_text())
    entry = info["evu_sft"]
    assert entry["file_name"] == out.name and (tmp_path / entry["file_name"]).is_file()
    assert entry["formatting"] == "sharegpt"
    assert entry["columns"] == {"messages": "conversations", "system": "system"}
    row = json.loads(out.read_text())[0]
    tags = entry["tags"]
    assert [t[tags["role_tag"]] for t in row["conversations"]] == [tags["user_tag"], tags["assistant_tag"]]
    # a second export into the same folder adds its entry and keeps the first
    evu.export(sw_run, "sharegpt", out=tmp_path / "other.jsonl")
    assert set(json.loads((tmp_path / "dataset_info.json").read_text())) == {"evu_sft", "other"}


def test_chained_mode_gives_one_sample_per_composition_step(sw_chained_run, tmp_path):
    result = evu.export(sw_chained_run, "messages", out=tmp_path / "c.jsonl")
    steps = [s.step for s in result.selection.samples]
    record = json.loads((sw_chained_run / "episodes.jsonl").read_text().splitlines()[0])
    assert steps[:5] == ["estimate", "verify", "update", "plan", "act"]  # the first env step plans
    assert steps[5:9] == ["estimate", "verify", "update", "act"]
    assert len(steps) == sum(len(s["calls"]) for s in record["trajectory"]) == 5 + 4 * (record["steps"] - 1)
    act = json.loads(result.path.read_text().splitlines()[4])["messages"]
    assert act[-1]["content"].startswith("Action: ") and "Belief State:" in act[1]["content"]


def test_folder_out_and_wrong_suffix(sw_run, tmp_path):
    folder = tmp_path / "folder"
    result = evu.export(sw_run, "verl", out=folder)
    assert result.path == folder / "sft.parquet" and result.card == folder / "sft.card.md"
    with pytest.raises(evu.EvuError, match="parquet"):
        evu.export(sw_run, "verl", out=tmp_path / "x.jsonl")
    with pytest.raises(evu.UnknownNameError, match="sharegpt"):
        evu.export(sw_run, "alpaca", out=tmp_path / "x.jsonl")
    with pytest.raises(evu.EvuError, match="not a run directory"):
        evu.export(tmp_path / "nothing", "messages", out=tmp_path / "x.jsonl")


def test_export_never_replaces_a_users_file(sw_run, tmp_path):
    """Issue 25: `--out sft.jsonl` in a project folder overwrote the project's README.md."""
    project = tmp_path / "project"
    project.mkdir()
    readme = project / "README.md"
    readme.write_text("# my project\n")
    result = evu.export(sw_run, "messages", out=project / "sft.jsonl")
    assert readme.read_text() == "# my project\n"
    assert result.card == project / "sft.card.md" and result.card.is_file()
    assert sorted(p.name for p in project.iterdir()) == ["README.md", "sft.card.md", "sft.jsonl"]
    # the data file or the card already there: refused, both left as they are, unless overwrite
    data, card = result.path.read_bytes(), result.card.read_bytes()
    result.path.write_text("mine\n")
    with pytest.raises(evu.EvuError, match="sft.jsonl: a file is already there; pass --overwrite"):
        evu.export(sw_run, "prompt-completion", out=project / "sft.jsonl")
    assert result.path.read_text() == "mine\n" and result.card.read_bytes() == card
    result.path.unlink()
    with pytest.raises(evu.EvuError, match="sft.card.md: a file is already there"):
        evu.export(sw_run, "messages", out=project / "sft.jsonl")
    assert not result.path.exists()  # nothing written when refused
    again = evu.export(sw_run, "messages", out=project / "sft.jsonl", overwrite=True)
    assert again.path.read_bytes() == data and again.card.read_bytes() == card


def test_dataset_info_keeps_a_users_entries_and_refuses_to_change_them(sw_run, tmp_path):
    info_path = tmp_path / "dataset_info.json"
    users = {"alpaca_en": {"file_name": "alpaca_en.json"}, "evu_sft": {"file_name": "my_own.json"}}
    info_path.write_text(json.dumps(users))
    with pytest.raises(evu.EvuError, match="already has a 'evu_sft' entry of its own; pass --overwrite"):
        evu.export(sw_run, "sharegpt", out=tmp_path / "evu_sft.json")
    assert json.loads(info_path.read_text()) == users and not (tmp_path / "evu_sft.json").exists()
    evu.export(sw_run, "sharegpt", out=tmp_path / "other.json")
    info = json.loads(info_path.read_text())
    assert info["alpaca_en"] == users["alpaca_en"] and info["evu_sft"] == users["evu_sft"]
    assert info["other"]["file_name"] == "other.json"
    evu.export(sw_run, "sharegpt", out=tmp_path / "evu_sft.json", overwrite=True)
    assert json.loads(info_path.read_text())["evu_sft"]["file_name"] == "evu_sft.json"
    info_path.write_text("not json")  # a registry we cannot read is never rewritten
    with pytest.raises(evu.EvuError, match="not readable JSON; left as it is"):
        evu.export(sw_run, "sharegpt", out=tmp_path / "third.json")
    assert info_path.read_text() == "not json"
