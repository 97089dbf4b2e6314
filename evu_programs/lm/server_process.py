"""The embedded llama.cpp server in a child process of its own.

xllamacpp holds the GIL while its server starts (the main thread stalled 0.94 of 1.17 s when
the start ran in a thread, measured here), so an in-process start overlaps nothing. In a child
process the weights load on another core while the parent imports DSPy, loads its tasks and
builds its program; `evu run` spawns it before those imports (`spawn_early`), and the first
`local_lm()` for the same model takes it over instead of starting another.

The protocol is one JSON line each way: the parent writes the `ServerSpec` on the child's stdin,
the child answers `{"url": ..., "staging": ...}` (or `{"error": ..., "message": ...}`) on its
stdout. The child then serves until its stdin closes, which happens when the parent stops it
(`ServerProcess.stop`) or dies in any way, SIGKILL included; it then removes its slot staging
folder and exits at once. No signal from the parent is needed, so a child spawned from a
short-lived thread is not taken down with it (as `PR_SET_PDEATHSIG` would do).

This module imports nothing heavy: `evu run` uses it before DSPy is loaded."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

from evu_programs.errors import EvuError, MissingDependencyError
from evu_programs.lm.local_models import LocalModel
from evu_programs.settings import LOCAL_VERBOSITY
from evu_programs.util.threads import compute_threads

__all__ = [
    "ServerSpec",
    "ServerProcess",
    "spec_for",
    "weights_of",
    "spawn_early",
    "take_early",
    "stop_early",
    "INSTALL_HINT",
]

INSTALL_HINT = 'pip install -e ".[local]"'
_READY_TIMEOUT_S = 600.0  # a first start on a loaded machine reads a few hundred MB of weights


@dataclass(frozen=True)
class ServerSpec:
    """What the child starts: llama.cpp's settings for one model (all JSON-able)."""

    weights: str
    alias: str
    n_ctx: int
    jinja: bool
    chat_template: str
    verbosity: int
    threads: int

    def to_line(self) -> bytes:
        return (json.dumps(asdict(self)) + "\n").encode()


def weights_of(model: LocalModel) -> Path:
    """The GGUF file of `model`; `MissingDependencyError` (the install command) when absent."""
    try:
        return model.locate()
    except (ImportError, FileNotFoundError) as exc:
        raise MissingDependencyError(
            f"the weights of local model {model.name!r} are not installed; install them with: {model.install}"
        ) from exc


def spec_for(model: LocalModel) -> ServerSpec:
    """How `model` is served now (`EVU_LOCAL_THREADS`, `EVU_LOCAL_VERBOSITY` read at this call)."""
    return ServerSpec(
        weights=str(weights_of(model)),
        alias=model.name,
        n_ctx=model.n_ctx,
        jinja=model.jinja,
        chat_template=model.chat_template,
        verbosity=LOCAL_VERBOSITY.get(),
        threads=compute_threads(),
    )


class ServerProcess:
    """A child process serving one model (spawned when made); `ready()` waits for its address."""

    def __init__(self, spec: ServerSpec):
        self.spec = spec
        self.pid = os.getpid()  # the process that owns the child (a forked copy must not stop it)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "evu_programs.lm.server_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,  # llama.cpp's log lines reach the parent's stderr, as in-process ones did
        )
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(spec.to_line())
            self._proc.stdin.flush()
        except BrokenPipeError:  # it died at once: `ready()` reports how it exited
            pass
        self._lock = threading.Lock()
        self._answer: dict[str, Any] | None = None

    def ready(self, timeout: float = _READY_TIMEOUT_S) -> tuple[str, Path]:
        """The server's base URL and its slot staging folder, once it listens. Raises
        `MissingDependencyError` (xllamacpp missing) or `EvuError` (it failed to start), one line."""
        with self._lock:
            if self._answer is None:
                self._answer = _read_answer(self._proc, timeout)
        answer = self._answer
        if "error" in answer:
            self.stop()
            message = str(answer.get("message", "")).splitlines()[0] if answer.get("message") else ""
            if answer["error"] == "missing":
                raise MissingDependencyError(
                    f"the embedded local model needs xllamacpp; install it with: {INSTALL_HINT} ({message})"
                )
            raise EvuError(f"the embedded model's server did not start: {message or answer['error']}")
        return str(answer["url"]).rstrip("/"), Path(answer["staging"])

    def alive(self) -> bool:
        return self._proc.poll() is None

    def stop(self, timeout: float = 30.0) -> None:
        """Close the child's stdin (it exits at once) and reap it; killed if it has not exited
        within `timeout` seconds. Does nothing in a forked copy of the owner."""
        if os.getpid() != self.pid:
            return
        try:
            if self._proc.stdin is not None and not self._proc.stdin.closed:
                self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        staging = (self._answer or {}).get("staging")
        if staging:  # the child removes it; this covers a child that was killed
            shutil.rmtree(staging, ignore_errors=True)


def _read_answer(proc: subprocess.Popen[bytes], timeout: float) -> dict[str, Any]:
    """The child's one JSON line; an error answer when it exits or stays silent."""
    assert proc.stdout is not None
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    reader.start()
    reader.join(timeout)
    line = got[0] if got else b""
    if not line:
        if reader.is_alive():
            proc.kill()
        code = proc.wait()
        return {"error": "exited", "message": f"it exited with code {code} before it listened"}
    try:
        answer = json.loads(line)
    except json.JSONDecodeError:
        return {"error": "garbled", "message": line.decode(errors="replace").strip()[:200]}
    return answer if isinstance(answer, dict) else {"error": "garbled", "message": str(answer)[:200]}


# -- the early start (`evu run`, before DSPy is imported) -----------------------------------------
_early_lock = threading.Lock()
_early: dict[ServerSpec, ServerProcess] = {}


def spawn_early(spec: ServerSpec) -> None:
    """Spawn the server for `spec` now, for the first `take_early(spec)` to take over."""
    with _early_lock:
        if spec not in _early:
            _early[spec] = ServerProcess(spec)


def take_early(spec: ServerSpec) -> ServerProcess | None:
    """The server `spawn_early(spec)` spawned in this process, handed over once; else None."""
    with _early_lock:
        proc = _early.pop(spec, None)
    if proc is not None and (proc.pid != os.getpid() or not proc.alive()):
        return None
    return proc


def stop_early() -> None:
    """Stop every early server nobody took over (the run was refused before its model started)."""
    with _early_lock:
        left = list(_early.values())
        _early.clear()
    for proc in left:
        proc.stop()


# -- the child ------------------------------------------------------------------------------------
def _has_gpu(xlc: Any) -> bool:
    """Whether llama.cpp sees a GPU (a discrete or integrated one) to offload layers to."""
    try:
        return any("GPU" in getattr(d.get("type"), "name", str(d.get("type"))) for d in xlc.get_device_info())
    except Exception:  # an older binding without the call: keep llama.cpp's default
        return True


def _serve(spec: ServerSpec, out: IO[str]) -> tuple[Any, str] | None:
    """Start the server for `spec` and write the ready line (or the error line) to `out`; the
    server object and its staging folder, None when it did not start."""
    try:
        import xllamacpp as xlc
    except ImportError as exc:
        out.write(json.dumps({"error": "missing", "message": str(exc)}) + "\n")
        out.flush()
        return None
    params = xlc.CommonParams()
    params.model.path = spec.weights
    params.model_alias = spec.alias
    params.n_ctx = spec.n_ctx
    params.n_parallel = 1  # one slot: the whole context for one request, the prompt cache kept
    params.cache_prompt = True
    params.port = 0  # the server binds a free port and reports it in listening_address
    params.hostnames = ["127.0.0.1"]
    params.use_jinja = spec.jinja  # else the llama.cpp built-in template named below
    if not spec.jinja:
        params.chat_template = spec.chat_template
    params.verbosity = spec.verbosity
    params.cpuparams.n_threads = spec.threads
    params.cpuparams_batch.n_threads = spec.threads
    # llama.cpp's fit pass loads the model once more to size its layers and context for a GPU's
    # memory: ~1.4 s of a 2.5 s start here (measured), spent for nothing without a GPU.
    params.fit_params = _has_gpu(xlc)
    staging = tempfile.mkdtemp(prefix="evu-slots-")
    params.slot_save_path = f"{staging}{os.sep}"  # llama.cpp appends the file name to it as is
    try:
        server = xlc.Server(params)  # returns once the model is loaded and the port is bound
    except Exception as exc:
        shutil.rmtree(staging, ignore_errors=True)
        out.write(json.dumps({"error": "failed", "message": str(exc) or type(exc).__name__}) + "\n")
        out.flush()
        return None
    out.write(json.dumps({"url": str(server.listening_address), "staging": staging}) + "\n")
    out.flush()
    return server, staging


def main() -> None:
    """The child: read the spec, serve, and exit as soon as stdin closes."""
    spec = ServerSpec(**json.loads(sys.stdin.readline()))
    started = _serve(spec, sys.stdout)
    if started is None:
        sys.exit(1)
    _server, staging = started
    sys.stdin.read()  # returns at EOF: the parent stopped us or died
    shutil.rmtree(staging, ignore_errors=True)
    os._exit(0)  # the server's threads end with the process; nothing of theirs needs a flush


atexit.register(stop_early)

if __name__ == "__main__":
    main()
