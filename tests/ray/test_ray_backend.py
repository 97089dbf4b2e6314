"""Episodes on a local Ray cluster (started by the tests, 2 CPUs) give the run directory threads give."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import evu_programs as evu
from evu_programs.testing.lightenv import LIGHT_SPEC
from evu_programs.testing.mock_server import MockServer, reply_for
from evu_programs.testing.scripted import ScriptedLM, gold_responder

ray = pytest.importorskip("ray") if not os.environ.get("CI") else __import__("ray")
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cluster():
    tmp = tempfile.mkdtemp(prefix="evuray", dir="/tmp")  # Ray's socket paths must stay under 108 bytes
    os.environ["RAY_TMPDIR"] = tmp
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=tmp)
    yield
    ray.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)


def _view(records):
    return [
        (r.episode_id, r.success, r.score, [(s.action, s.valid, s.fields) for s in r.trajectory])
        for r in records
    ]


def test_light_env_records_equal_under_threads_and_ray(cluster, tmp_path):
    common = dict(env=LIGHT_SPEC, split="seen", limit=6, workers=3, cache_dir=tmp_path / "cache")
    threads = evu.run("react+evu", out=tmp_path / "t", model=ScriptedLM(reply_for), **common)
    on_ray = evu.run("react+evu", out=tmp_path / "r", model=ScriptedLM(reply_for), backend="ray", **common)
    assert _view(threads.records) == _view(on_ray.records)
    assert all(r.success for r in on_ray.records)
    manifest = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert (
        manifest["backend"] == "ray"
        and manifest["cluster"]["nodes"] == 1
        and manifest["cluster"]["cpus"] == 2
    )


def test_scienceworld_gold_episodes_equal_under_threads_and_ray(cluster, sw_spec, tmp_path):
    tasks = [t for t in evu.tasks("scienceworld", split="unseen") if t.name == "find-plant"][:2]
    from evu_programs.envs.scienceworld.env import ScienceWorldTextEnv

    engine = ScienceWorldTextEnv()
    gold = [a for t in tasks for a in engine.expert_actions(t)]
    engine.close()
    common = dict(env="scienceworld", tasks=tasks, workers=1, cache_dir=tmp_path / "cache")
    threads = evu.run("react+evu", out=tmp_path / "t", model=ScriptedLM(gold_responder(gold)), **common)
    on_ray = evu.run(
        "react+evu", out=tmp_path / "r", model=ScriptedLM(gold_responder(gold)), backend="ray", **common
    )
    assert [r.success for r in threads.records] == [True, True]
    assert _view(threads.records) == _view(on_ray.records)


def _kill_once(marker: Path):
    """A responder that kills its own process on the first call anywhere, then plays on.

    Exactly one process dies: the marker is created with O_EXCL, so of two actors that ask at
    the same moment only the one that made the file kills itself. (A check-then-write here let
    both die under load; a retry then sent to the second, dying actor failed twice.)"""

    def respond(messages):
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return reply_for(messages)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)
        return reply_for(messages)  # not reached

    return respond


def test_an_actor_killed_mid_episode_is_retried_once(cluster, tmp_path):
    marker = tmp_path / "killed"
    result = evu.run("react", env=LIGHT_SPEC, split="seen", limit=3, workers=2, out=tmp_path / "r",
                     model=ScriptedLM(_kill_once(marker)), backend="ray")  # fmt: skip
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # an actor died, not the driver
    ids = [
        json.loads(line)["episode_id"]
        for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()
    ]
    assert sorted(ids) == sorted(set(ids)) and len(ids) == 3
    assert all(r.error is None and r.success for r in result.records)


def _actor_pids() -> set[int]:
    from evu_programs.runs import ray_backend

    return set(ray.get([a.pid.remote() for a in ray_backend._POOL.actors]))


def test_threaded_actors_are_few_and_kept_for_the_next_run(cluster, tmp_path):
    """4 episodes in flight on a 2-CPU cluster: 2 actor processes, which the next run reuses."""
    from evu_programs.runs import ray_backend

    common = dict(env=LIGHT_SPEC, split="seen", limit=8, workers=4, backend="ray")
    first = evu.run("react", out=tmp_path / "a", model=ScriptedLM(reply_for), **common)
    assert ray_backend.kept_actors() == 2
    before = _actor_pids()
    second = evu.run("react+evu", out=tmp_path / "b", model=ScriptedLM(reply_for), **common)
    assert _actor_pids() == before and len(before) == 2 and os.getpid() not in before
    assert all(r.success for r in first.records + second.records)
    assert {r.variant for r in second.records} == {"react+evu"}  # the kept actors took the new recipe


def test_every_episode_of_a_killed_threaded_actor_is_retried(cluster, tmp_path):
    """Two episodes in flight per actor: the actor dies with both, and each is played again once."""
    marker = tmp_path / "killed"
    result = evu.run("react", env=LIGHT_SPEC, split="seen", limit=6, workers=4, out=tmp_path / "r",
                     model=ScriptedLM(_kill_once(marker)), backend="ray")  # fmt: skip
    assert marker.exists() and int(marker.read_text()) not in _actor_pids() | {os.getpid()}
    ids = [
        json.loads(line)["episode_id"]
        for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()
    ]
    assert sorted(ids) == sorted(set(ids)) and len(ids) == 6
    assert all(r.error is None and r.success for r in result.records)


_DRIVER = """
import sys, dspy, evu_programs as evu
from evu_programs.testing.lightenv import LIGHT_SPEC
lm = dspy.LM("openai/mock", api_base=sys.argv[1], api_key="mock", temperature=0.0, cache=False)
evu.run("react", env=LIGHT_SPEC, split="seen", limit=8, workers=2, out=sys.argv[2], model=lm, backend="ray",
        resume=len(sys.argv) > 3)
"""


def test_driver_killed_then_resumed_under_ray(tmp_path):
    out = tmp_path / "run"
    short = tempfile.mkdtemp(prefix="evuray", dir="/tmp")  # Ray's socket paths must stay under 108 bytes
    env = {**os.environ, "RAY_TMPDIR": short}
    with MockServer(latency=0.3, process=True) as server:
        proc = subprocess.Popen([sys.executable, "-c", _DRIVER, server.api_base, str(out)], env=env, cwd=REPO)
        deadline = time.time() + 240
        while time.time() < deadline:
            lines = (
                (out / "episodes.jsonl").read_text().splitlines() if (out / "episodes.jsonl").exists() else []
            )
            if len(lines) >= 2:
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        # stop the cluster the killed driver started, and only that one (its processes name its temp
        # dir): `ray stop` would also stop this test session's cluster, and this process with it
        subprocess.run(["pkill", "-9", "-f", short], capture_output=True)
        time.sleep(1)
        done = subprocess.run([sys.executable, "-c", _DRIVER, server.api_base, str(out), "resume"], env=env,
                              cwd=REPO, timeout=300)  # fmt: skip
    assert done.returncode == 0
    ids = [json.loads(line)["episode_id"] for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) == 8
    shutil.rmtree(short, ignore_errors=True)


def test_bad_address_is_one_line_exit_2(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "evu_programs", "run", "--backend", "ray", "--ray-address", "127.0.0.1:1",
         "--model", "openai/gpt-4o-mini", "--limit", "1", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=300, cwd=REPO, env={**os.environ, "OPENAI_API_KEY": "sk-x"},
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("evu: error")]
    assert len(errors) == 1 and "cannot reach the Ray cluster at 127.0.0.1:1" in errors[0]
    assert "Traceback" not in done.stderr


def test_actors_on_one_node_share_the_disk_cache(cluster, tmp_path):
    """A second run into a new directory with the same cache makes no provider call from any actor."""
    import dspy

    common = dict(
        env=LIGHT_SPEC, split="seen", limit=4, workers=2, cache_dir=tmp_path / "cache", backend="ray"
    )
    with MockServer(latency=0.0) as server:
        lm = dspy.LM("openai/mock", api_base=server.api_base, api_key="mock", temperature=0.0, cache=True)
        first = evu.run("react", out=tmp_path / "a", model=lm, **common)
        asked = server.requests()
        second = evu.run("react", out=tmp_path / "b", model=lm, **common)
        assert asked > 0 and server.requests() == asked
    assert _view(first.records) == _view(second.records)
    assert all(c.cached for r in second.records for s in r.trajectory for c in s.calls)
