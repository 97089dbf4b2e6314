"""Every python and shell example of the README and the docs pages runs, so the docs cannot
drift from the code (how a block is run, and the few it may rewrite or skip:
tests/docs/markdown_examples.py; docs/docs-tests.md says the same for readers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from markdown_examples import (
    RUN_LANGUAGES,
    Block,
    MarkdownExampleError,
    example_pages,
    read_blocks,
)

ROOT = Path(__file__).resolve().parents[2]
RUNNER = Path(__file__).resolve().parent / "run_page.py"
PAGE_TIMEOUT = 900  # seconds for one page's examples


def _pages() -> list[tuple[Path, list[Block]]]:
    return [(page, read_blocks(page, ROOT)) for page in example_pages(ROOT) if page.exists()]


def _readable_pages() -> list[tuple[Path, list[Block]]]:
    """The pages whose Markdown reads (a page that does not fails `test_every_page_reads`)."""
    pages = []
    for page in example_pages(ROOT):
        try:
            pages.append((page, read_blocks(page, ROOT)))
        except MarkdownExampleError:
            continue
    return pages


def _page_params() -> list:
    params = []
    for page, blocks in _readable_pages():
        if not any(b.runs for b in blocks):
            continue
        marks = sorted({m for b in blocks if b.runs for m in b.marks})
        params.append(
            pytest.param(
                page, blocks, id=str(page.relative_to(ROOT)), marks=[getattr(pytest.mark, m) for m in marks]
            )
        )
    return params


def scripts_dir() -> str:
    """Where this interpreter's console scripts (`evu`) are installed."""
    return sysconfig.get_path("scripts")


def example_env(mock_base: str, **extra: str) -> dict[str, str]:
    """The environment an example process gets: the suite's own (hermetic) plus the mock server
    behind every `openai/...` model string and a key it accepts. The scripts folder of the
    interpreter running the tests comes first on PATH, so `evu` is the one installed beside it
    even when its venv is not activated (`<venv>/bin/python -m pytest`, as IDEs run it)."""
    return {
        **os.environ,
        "PATH": os.pathsep.join([scripts_dir(), os.environ.get("PATH", "")]),
        "OPENAI_API_BASE": mock_base,
        "OPENAI_BASE_URL": mock_base,
        "OPENAI_API_KEY": "docs-example-key",
        "HF_HUB_OFFLINE": "1",
        "PYTHONUNBUFFERED": "1",
        **extra,
    }


def run_blocks(blocks: list[Block], workdir: Path, env: dict[str, str], fixtures: dict[str, str]):
    """Run the blocks that run (in order, one process); return the finished process."""
    payload = [
        {"where": b.where, "path": str(b.path), "line": b.line, "language": b.language,
         "code": b.prepared(fixtures), "setup": b.prepared_setup(fixtures)}
        for b in blocks if b.runs
    ]  # fmt: skip
    spec = workdir / ".docs-blocks.json"
    spec.write_text(json.dumps(payload))
    return subprocess.run(
        [sys.executable, str(RUNNER), str(spec)],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=PAGE_TIMEOUT,
    )


def _needs(blocks: list[Block], word: str) -> bool:
    return any(b.names(word) for b in blocks)


def test_every_page_reads():
    """Every fence names a language and every docs-test directive is well formed; the skipped
    blocks are only of the allowed kinds (the parser refuses others)."""
    pages = _pages()
    assert len(pages) >= 10
    examples = [b for _, blocks in pages for b in blocks if b.language in RUN_LANGUAGES]
    assert sum(b.runs for b in examples) >= 20
    skipped = [f"{b.where} ({b.skip})" for b in examples if b.skip]
    assert len(skipped) <= 8, f"too many examples skipped: {skipped}"


@pytest.mark.parametrize(("page", "blocks"), _page_params())
def test_page_examples(page: Path, blocks: list[Block], tmp_path: Path, mock_base: str, request):
    fixtures = {}
    extra = {}
    if _needs(blocks, "{tiny_lm}"):
        fixtures["tiny_lm"] = str(request.getfixturevalue("tiny_lm"))
    if _needs(blocks, "alfworld"):
        data = request.getfixturevalue("alfworld_data")
        fixtures["alfworld_data"] = str(data)
        extra["ALFWORLD_DATA"] = str(data)
    extra["EVU_CACHE_DIR"] = str(tmp_path / ".cache")  # each page starts with no cached call
    done = run_blocks(blocks, tmp_path, example_env(mock_base, **extra), fixtures)
    assert done.returncode == 0, f"{page.relative_to(ROOT)}:\n{(done.stdout + done.stderr)[-6000:]}"


def test_a_failing_example_fails_at_its_markdown_line(tmp_path: Path):
    """The check bites: a python block that raises and a shell command that fails each stop
    the page, named by file and line; a rewrite that matches nothing is refused."""
    page = tmp_path / "page.md"
    page.write_text(
        "# t\n\n```python\nx = 1\n```\n\n<!-- docs-test: rewrite 2 => 0 -->\n"
        "```python\nprint(1 / (x * 2))\n```\n\n```bash\nfalse\n```\n"
    )
    blocks = read_blocks(page, tmp_path)
    assert [b.line for b in blocks] == [4, 9, 13]
    done = run_blocks(blocks, tmp_path, dict(os.environ), {})
    assert done.returncode == 1
    assert "docs example failed: page.md:9" in done.stdout
    assert 'File "page.md", line 9' in done.stderr and "ZeroDivisionError" in done.stderr
    done = run_blocks([blocks[0], blocks[2]], tmp_path, dict(os.environ), {})
    assert done.returncode == 1 and "docs example failed: page.md:13: a command exited 1" in done.stdout
    stale = Block(Path("page.md"), 3, "bash", "evu envs\n", rewrites=[("--steps 30", "--steps 1")])
    with pytest.raises(MarkdownExampleError, match="matches nothing"):
        stale.prepared({})


def test_examples_find_the_evu_beside_the_interpreter(tmp_path: Path, monkeypatch):
    """With a PATH that holds no `evu` (a venv's python run without activating the venv), a shell
    example still runs the `evu` installed beside the interpreter running the tests."""
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    page = tmp_path / "page.md"
    page.write_text("# t\n\n```bash\ncommand -v evu > where.txt\nevu envs > envs.txt\n```\n")
    done = run_blocks(read_blocks(page, tmp_path), tmp_path, example_env("http://127.0.0.1:9"), {})
    assert done.returncode == 0, done.stdout + done.stderr
    assert Path((tmp_path / "where.txt").read_text().strip()).parent == Path(scripts_dir())
    assert "scienceworld" in (tmp_path / "envs.txt").read_text()


@pytest.mark.parametrize(
    "text",
    [
        "```\nevu envs\n```\n",  # no language
        "<!-- docs-test: skip because: slow -->\n```bash\nevu envs\n```\n",  # not an allowed kind
        "<!-- docs-test: rewrite a -->\n```bash\nevu envs\n```\n",  # no NEW
        "<!-- docs-test: slow -->\n\nSome prose.\n\n```bash\nevu envs\n```\n",  # not just before
        "<!-- docs-test: slow -->\n```text\nevu envs\n```\n",  # not an example
    ],
)
def test_malformed_markdown_is_refused(tmp_path: Path, text: str):
    page = tmp_path / "page.md"
    page.write_text(text)
    with pytest.raises(MarkdownExampleError):
        read_blocks(page, tmp_path)


def test_api_pages_cover_every_public_name():
    """docs/api/ documents each name `import evu_programs` offers, once, from its home module
    (docs/hooks.py expands each page's `<!-- api-names: GROUP -->` line from `_HOMES`)."""
    import importlib.util

    import evu_programs

    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    assert hooks.public_homes() == evu_programs._HOMES
    pages = "\n".join(p.read_text() for p in (ROOT / "docs" / "api").glob("*.md"))
    expanded = [
        e for group in hooks.GROUPS if f"<!-- api-names: {group} -->" in pages for e in hooks.entries(group)
    ]
    wanted = [f"::: {home}.{name}" for name, home in evu_programs._HOMES.items()]
    assert sorted(expanded) == sorted(wanted)
