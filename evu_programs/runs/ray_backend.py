"""Episodes on a Ray cluster: one actor per worker, each with its own program copy and env.

The driver ships each actor a *recipe*, not the program: the variant and env spec by name when
they are registered (by value, through Ray's cloudpickle, when they are your own), the
`ProgramConfig`, the resolved constraint and the program's saved state (demos, instructions), so a
compiled program plays on the cluster exactly as it does here. Envs never cross a process. The
LM is made inside the actor from the run's model string (credentials come from the actor's own
environment); an LM object given to `run()` is shipped as it is, and so is the embedded model's
(its server runs in the driver, reachable on this node only, so a multi-node cluster refuses it).
Finished records stream back and the driver stays the only writer of the run directory.

An actor that dies (its process killed, the node lost) has its episode retried once on a new
actor; a second death records the episode as an error. Ctrl-C kills the actors and keeps every
finished episode."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator, Sequence
from typing import Any

import dspy

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import env_names, get_spec
from evu_programs.errors import EvuError, MissingDependencyError
from evu_programs.lm.backends import is_local
from evu_programs.program.agent import EvuProgram
from evu_programs.program.variants import Variant, get_variant, variants
from evu_programs.records import EpisodeRecord

__all__ = ["check_address", "connect", "ray_episodes", "cluster_facts"]


def _ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError('the Ray backend needs ray: pip install -e ".[ray]"') from exc
    return ray


def check_address(address: str | None) -> None:
    """Fail fast (one line) on a HOST:PORT where no Ray head answers; Ray itself would retry for
    minutes. `auto` and None are left to `connect`."""
    _ray()
    if not address or address == "auto" or address.startswith("ray://"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise EvuError(f"--ray-address must be auto or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
    except OSError as exc:
        raise EvuError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


def connect(address: str | None) -> bool:
    """Join the cluster at `address` ("auto" or HOST:PORT), or start a local one sized to this
    machine when None. Returns True when this call started the cluster (the caller stops it)."""
    ray = _ray()
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    try:
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=os.cpu_count() or 1, **options)
    except (ConnectionError, ValueError, RuntimeError, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise EvuError(
            f"cannot reach the Ray cluster at {address or 'a new local cluster'}: {first}"
        ) from None
    return not address


def cluster_facts() -> dict[str, Any]:
    """Nodes and CPUs of the connected cluster (for the manifest)."""
    ray = _ray()
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    return {"nodes": len(nodes), "cpus": int(ray.cluster_resources().get("CPU", 0))}


def _same_steps(a: Variant, b: Variant) -> bool:
    return [(s.name, s.outputs) for s in a.steps] == [(s.name, s.outputs) for s in b.steps]


def _recipe(program: EvuProgram) -> dict[str, Any]:
    registered_variant = (
        program.variant.name in variants() and get_variant(program.variant.name) == program.variant
    )
    spec = program.spec
    registered_spec = spec.name in env_names() and get_spec(spec.name) is spec
    return {
        "variant": program.variant.name if registered_variant else program.variant,
        "spec": spec.name if registered_spec else spec,
        "config": program.config.model_dump(),
        "constraint": (program.constraint.kind, program.constraint.backend),
        "state": program.dump_state(),
    }


def _rebuild(recipe: dict[str, Any]) -> EvuProgram:
    from evu_programs.lm.constraint import Constraint
    from evu_programs.program.config import ProgramConfig

    variant = recipe["variant"] if isinstance(recipe["variant"], Variant) else get_variant(recipe["variant"])
    spec = recipe["spec"] if isinstance(recipe["spec"], EnvSpec) else get_spec(recipe["spec"])
    kind, backend = recipe["constraint"]
    program = EvuProgram(variant, spec, ProgramConfig(**recipe["config"]), Constraint(kind, backend))
    program.load_state(recipe["state"])
    return program


def _portable_lm(lm: dspy.BaseLM) -> Any:
    """What an actor needs to make `lm` again: a plain `dspy.LM` (which holds locks, so it does not
    pickle) travels as its model and settings; any other LM class must pickle itself."""
    if type(lm) is dspy.LM:
        engine = lm.engine if isinstance(getattr(lm, "engine", None), str) else None
        extra = {"engine": engine} if engine else {}
        return ("dspy.LM", lm.model, {"model_type": lm.model_type, "cache": lm.cache,
                                      "num_retries": lm.num_retries, **extra, **lm.kwargs})  # fmt: skip
    return lm


def _unpack_lm(shipped: Any) -> dspy.BaseLM:
    if isinstance(shipped, tuple) and shipped[0] == "dspy.LM":
        return dspy.LM(shipped[1], **shipped[2])
    return shipped


class _EpisodeActor:
    """Plays episodes with its own program copy, env and LM (a Ray actor class)."""

    def __init__(self, recipe: dict[str, Any], lm: Any, lm_settings: dict[str, Any]):
        from evu_programs.lm.configure import configure_cache, make_lm

        configure_cache(lm_settings.pop("cache_dir"))
        self.model = lm_settings.pop("model")
        self.lm = _unpack_lm(lm) if lm is not None else make_lm(self.model, **lm_settings)
        self.program = _rebuild(recipe)

    def play(self, task: Task) -> str:
        from evu_programs.runs.episode import play_episode

        return play_episode(self.program, task, self.lm, self.model).model_dump_json()

    def pid(self) -> int:
        return os.getpid()


def ray_episodes(
    program: EvuProgram,
    todo: Sequence[Task],
    lm: dspy.BaseLM,
    *,
    model: str,
    workers: int,
    ship_lm: bool,
    lm_settings: dict[str, Any],
) -> Iterator[EpisodeRecord]:
    """Play `todo` on `workers` actors; yields each finished record as it arrives.

    `ship_lm` sends the driver's LM object to the actors (an LM given to `run()`, or the embedded
    model's); otherwise each actor makes its own from `model` and `lm_settings`."""
    ray = _ray()
    facts = cluster_facts()
    if ship_lm and is_local(model) and facts["nodes"] > 1:
        raise EvuError(
            "the embedded local model runs in this process: on a multi-node Ray cluster each node would need "
            "its own; use a served model (--model openai/..., hosted_vllm/...) with --backend ray"
        )
    actor_class = ray.remote(num_cpus=0, max_restarts=0)(_EpisodeActor)
    recipe = ray.put(_recipe(program))
    settings = {"model": model, **lm_settings}
    shipped = ray.put(_portable_lm(lm)) if ship_lm else None

    def spawn() -> Any:
        return actor_class.remote(recipe, shipped, dict(settings))

    queue = list(todo)
    tries: dict[str, int] = {}
    pending: dict[Any, tuple[Any, Task]] = {}
    actors = [spawn() for _ in range(min(workers, len(queue)))]
    idle = list(actors)
    try:
        while queue or pending:
            while queue and idle:
                actor, task = idle.pop(), queue.pop(0)
                pending[actor.play.remote(task)] = (actor, task)
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            actor, task = pending.pop(ref)
            try:
                yield EpisodeRecord.model_validate_json(ray.get(ref))
                idle.append(actor)
            except ray.exceptions.RayActorError as exc:  # the actor's process died mid-episode
                tries[task.id] = tries.get(task.id, 0) + 1
                idle.append(spawn())  # a fresh actor takes its place
                if tries[task.id] < 2:
                    queue.insert(0, task)
                else:
                    first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else "actor died"
                    yield EpisodeRecord(
                        episode_id=task.id, task=task, variant=program.variant.name, mode=program.mode,
                        model=model, error=f"RayActorError: {first} (twice: the episode was retried once)",
                    )  # fmt: skip
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        for actor in {id(a): a for a in actors + idle}.values():
            ray.kill(actor)
