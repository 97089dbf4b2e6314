"""End to end with the embedded local model: two recorded steps probed (react, react+evu),
logprobs read, belief values finite, tables and both plots written. Slow: 2 CPU cores."""

from __future__ import annotations

import json
import math

import pytest

from evu_programs.probing import LogitProber, NoLogprobsError, probe_runs
from evu_programs.probing.stages import stage_names
from evu_programs.program.variants import get_variant
from evu_programs.testing.mock_server import MockServer

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    from evu_programs.lm.configure import configure_cache, make_lm

    configure_cache(tmp_path_factory.mktemp("cache"))
    return make_lm("local", max_tokens=48)


@pytest.mark.local_model
def test_two_steps_probed_end_to_end(local, scripted_runs, sw_engine, tmp_path):
    runs = [scripted_runs[("react", "fused")], scripted_runs[("react+evu", "fused")]]
    out = tmp_path / "probe"
    report = probe_runs(runs, local, out=out, cases="neglect", max_cases=1, per_case=2, env=sw_engine)
    assert report.cases == 2 and not report.skipped
    for variant in ("react", "react+evu"):
        rows = [r for r in report.rows if r.variant == variant]
        assert {r.stage for r in rows} == set(stage_names(get_variant(variant)))
        assert len(rows) == 2 * len(stage_names(get_variant(variant)))  # two questions at every stage
        assert {r.t for r in rows} == {1} and {r.case for r in rows} == {"effect-repeat"}
    for r in report.rows:
        assert math.isfinite(r.A) and math.isfinite(r.l_yes) and math.isfinite(r.l_no)
        assert r.A == pytest.approx((1 if r.answer else -1) * (r.s - r.b))
        assert r.l_yes <= 0 and r.l_no <= 0
    assert len({round(r.s, 6) for r in report.rows}) > 1  # readings depend on the context
    assert len(report.oracle) == 4 and len(report.actions) == 2
    assert all(math.isfinite(o.A_with) for o in report.oracle)
    names = {p.name for p in report.files}
    for name in ("probes.jsonl", "stages.csv", "stages.md", "oracle.csv", "consistency.json", "summary.json"):
        assert name in names
    for png in ("belief_by_stage.png", "oracle_bi.png"):
        data = (out / png).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert "react+evu | updated" in (out / "stages.md").read_text()
    matrix = json.loads((out / "consistency.json").read_text())
    assert set(matrix) <= {"react", "react+evu"} and all("matrix" in v for v in matrix.values())


def test_a_server_without_logprobs_is_refused_in_one_line():
    import dspy

    with MockServer(latency=0.0, max_seconds=60) as server:
        lm = dspy.LM("openai/mock", api_base=server.api_base, api_key="mock", cache=False)
        prober = LogitProber(lm)
        with pytest.raises(NoLogprobsError) as info:
            prober.ask([{"role": "user", "content": "Goal: find the plant"}], "Is the door open?")
    assert "returns no logprobs" in str(info.value) and "\n" not in str(info.value)


def test_a_provider_known_to_lack_logprobs_is_refused_before_any_call():
    import dspy

    with pytest.raises(NoLogprobsError, match="anthropic/claude-3-5-haiku-latest"):
        LogitProber(dspy.LM("anthropic/claude-3-5-haiku-latest", api_key="unused"))
