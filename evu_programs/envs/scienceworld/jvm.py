"""One ScienceWorld JVM: its command-line flags, its class cache, and the turns that the
engines sharing it take (`Jvm`).

Of a JVM start, most goes to loading, linking and first running the simulator's classes when
its Python interface object is first built and its first task loaded. The JVM's own cache of
that work is written once per ScienceWorld jar and Java runtime into the cache directory by the
first engine a process starts, and every later JVM maps it:
- on Java 25 and later (`java.AOT_MIN_MAJOR`), the ahead-of-time cache: the first JVM records
  its run (`-XX:AOTMode=record`), and when it exits one `-XX:AOTMode=create` run turns the
  record into the cache (classes loaded and linked, and the method profiles of the recorded
  run, so the JIT starts warm); later JVMs use it with `-XX:AOTCache`;
- on older runtimes, an application class-data-sharing archive (`-XX:ArchiveClassesAtExit`,
  dumped when that JVM exits; used with `-XX:SharedArchiveFile`).
A missing or stale cache only costs speed: the JVM checks it and falls back to loading classes
from the jar. `EVU_SW_CDS=0` turns either off."""

from __future__ import annotations

import hashlib
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from py4j.java_gateway import (
    CallbackServerParameters,
    GatewayParameters,
    JavaGateway,
    find_jar_path,
    launch_gateway,
)
from scienceworld.constants import BASEPATH, JAR_PATH

from evu_programs.envs.scienceworld.java import AOT_MIN_MAJOR, java_binary, java_major

if TYPE_CHECKING:
    from evu_programs.envs.scienceworld.simulator import Engine

__all__ = [
    "ENGINE_FLAGS",
    "Jvm",
    "background",
    "jvm_starts",
    "archive_file",
    "archive_kind",
    "cache_root",
    "cds_enabled",
    "runtime_tag",
]

#: Flags for a server that lives for one process, measured in benchmarks/perf/sw_engine.py and
#: sw_shared.py. The serial collector cuts a start's CPU and memory (parallel collector threads do
#: not pay back on few cores). The JIT keeps its default tiers: the C1-only compiler
#: (`-XX:TieredStopAtLevel=1`) starts a JVM with ~0.5 CPU-s less, but steps and task loads under
#: the full compiler take half the time once warm, which a JVM shared by several engines reaches
#: within its first episodes. One identity hash for every object (`hashCode=2`) makes the engine
#: list the members of a set (the objects in a room, in a container) in insertion order: with the
#: JVM's default hashes the order changes from one task load to the next, so an engine that had
#: loaded other tasks before, e.g. one kept from an earlier run, showed the same state in another
#: order (another prompt, a cache miss). It costs ~30% more CPU per task load and ~10% per step.
ENGINE_FLAGS: tuple[str, ...] = (
    "-XX:+UseSerialGC",
    "-XX:+UnlockExperimentalVMOptions",
    "-XX:hashCode=2",
)

_BUILDING_STALE_S = 600  # a `.building` marker older than this is from a process that died
_archive_lock = threading.Lock()
_building: set[Path] = set()  # archives a JVM of this process is writing


def cache_root() -> Path:
    """Where ScienceWorld's per-version files go (`EVU_CATALOGUE_DIR`, else ~/.cache/evu_programs)."""
    return Path(os.environ.get("EVU_CATALOGUE_DIR", Path.home() / ".cache" / "evu_programs"))


def cds_enabled() -> bool:
    return os.environ.get("EVU_SW_CDS", "1").strip().lower() not in {"0", "false", "no", "off"}


def _java() -> str:
    java = java_binary()
    if java is None:  # the spec's check_java says how to install one before any engine starts
        raise FileNotFoundError("no Java runtime for ScienceWorld (set EVU_JAVA or install one)")
    return java


def runtime_tag() -> str:
    """Names the jar and the Java runtime a cache was written for (a cache of another
    runtime or jar would be refused by the JVM, so it gets another file name)."""
    from importlib.metadata import version

    java = os.path.realpath(_java())
    jar = os.stat(JAR_PATH)
    try:
        java_mtime = os.stat(java).st_mtime_ns
    except OSError:
        java_mtime = 0
    digest = hashlib.sha1(f"{java}|{java_mtime}|{jar.st_size}|{jar.st_mtime_ns}".encode()).hexdigest()
    return f"{version('scienceworld')}-{digest[:10]}"


def archive_kind() -> str:
    """ "aot" (Java 25+: the ahead-of-time cache) or "cds" (a class-data-sharing archive)."""
    return "aot" if java_major(_java()) >= AOT_MIN_MAJOR else "cds"


def archive_file() -> Path:
    """The class cache for the installed ScienceWorld jar and the Java runtime in use."""
    suffix = ".aot" if archive_kind() == "aot" else ".jsa"
    return cache_root() / f"scienceworld-{runtime_tag()}{suffix}"


def _classpath() -> str:
    """The class path py4j's `launch_gateway` gives the JVM (its own jar, then ScienceWorld's):
    an AOT cache is only valid for the class path it was recorded with."""
    return os.pathsep.join((find_jar_path(), JAR_PATH))


def _claim_build(target: Path) -> Path | None:
    """A temporary path to write the cache to, if this process may build it (one builder per
    machine at a time, marked by `<cache>.building`)."""
    marker = target.with_suffix(".building")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        if marker.exists() and time.time() - marker.stat().st_mtime > _BUILDING_STALE_S:
            marker.unlink(missing_ok=True)  # its builder died: so did its dump, if any
            for dump in target.parent.glob(f"{target.stem}.*.tmp"):
                dump.unlink(missing_ok=True)
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
    except OSError:  # another process builds it, or the cache directory is read-only
        return None
    return target.with_suffix(f".{os.getpid()}.tmp")


#: the JVM's own log lines go to its stderr (discarded): on stdout, where py4j reads the
#: gateway's port, a warning about a stale cache would break the start
_QUIET_LOG = ("-Xlog:disable", "-Xlog:all=warning:stderr")


def _archive_flags() -> tuple[list[str], tuple[Path, Path] | None]:
    """JVM flags for the class cache, and (temporary dump, cache) when this JVM builds it."""
    if not cds_enabled():
        return [], None
    aot = archive_kind() == "aot"
    target = archive_file()
    if target.is_file():
        use = [f"-XX:AOTCache={target}"] if aot else [f"-XX:SharedArchiveFile={target}", "-Xshare:auto"]
        return [*_QUIET_LOG, *use] if aot else use, None
    with _archive_lock:
        if target in _building:
            return [], None
        dump = _claim_build(target)
        if dump is None:
            return [], None
        _building.add(target)
    if aot:  # the record; `_finish_archive` makes the cache of it
        return [*_QUIET_LOG, "-XX:AOTMode=record", f"-XX:AOTConfiguration={dump}"], (dump, target)
    return [f"-XX:ArchiveClassesAtExit={dump}"], (dump, target)


def _create_aot(record: Path, target: Path, options: list[str]) -> None:
    """Turn a recorded run into the AOT cache at `target` (one short JVM run, ~1 CPU-s)."""
    cache = target.with_suffix(f".{os.getpid()}.aot.tmp")
    kept = [o for o in options if not o.startswith(("-XX:AOTMode=", "-XX:AOTConfiguration="))]
    command = [_java(), *kept, "-XX:AOTMode=create", f"-XX:AOTConfiguration={record}",
               f"-XX:AOTCache={cache}", "-cp", _classpath()]  # fmt: skip
    try:
        done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
        if done.returncode == 0 and cache.is_file() and cache.stat().st_size > 0:
            os.replace(cache, target)
    finally:
        cache.unlink(missing_ok=True)


def _finish_archive(proc, dump: Path, target: Path, options: list[str]) -> None:  # noqa: ANN001
    """After the builder JVM exits: move its dump into place, or make the AOT cache of its
    record (or drop a partial one)."""
    try:
        proc.wait(timeout=60)
        if proc.returncode == 0 and dump.is_file() and dump.stat().st_size > 0:
            if any(o.startswith("-XX:AOTMode=record") for o in options):
                _create_aot(dump, target, options)
            else:
                os.replace(dump, target)
    except Exception:  # noqa: BLE001 - a cache is an optimisation; never fail a close on it
        pass
    finally:
        dump.unlink(missing_ok=True)
        target.with_suffix(".building").unlink(missing_ok=True)
        with _archive_lock:
            _building.discard(target)


_work = threading.local()


@contextmanager
def background() -> Iterator[None]:
    """Mark the JVM calls made inside as background work (engine starts and task loads ahead
    of need): at a JVM's turn, any caller that is not background goes first."""
    before, _work.background = getattr(_work, "background", False), True
    try:
        yield
    finally:
        _work.background = before


class _TurnLock:
    """A reentrant lock under which a waiting foreground caller goes before any background one
    (a plain lock hands a JVM back to the thread that just released it: a starter building one
    engine after another kept an env from its first observation until every engine was built)."""

    def __init__(self) -> None:
        self._ready = threading.Condition(threading.Lock())
        self._owner: int | None = None
        self._depth = 0
        self._waiting = 0  # foreground callers waiting

    def __enter__(self) -> None:
        me = threading.get_ident()
        behind = getattr(_work, "background", False)
        with self._ready:
            if self._owner == me:
                self._depth += 1
                return
            if not behind:
                self._waiting += 1
            try:
                while self._owner is not None or (behind and self._waiting):
                    self._ready.wait()
            finally:
                if not behind:
                    self._waiting -= 1
            self._owner, self._depth = me, 1

    def __exit__(self, *exc: Any) -> None:
        with self._ready:
            self._depth -= 1
            if self._depth == 0:
                self._owner = None
                self._ready.notify_all()


_starts_lock = threading.Lock()
_starts = 0


def jvm_starts() -> int:
    """ScienceWorld JVMs started by this process."""
    return _starts


class _Statics:
    """Handles on the simulator's static state, reached by reflection through the gateway: the
    id counter, and the objects behind two module fields that each engine gets its own of (the
    random generator under `scala.util.Random`, the list of simplifications in force)."""

    def __init__(self, gateway: JavaGateway) -> None:  # noqa: D107
        jvm = gateway.jvm
        find = jvm.java.lang.Class.forName

        def slot(module: str, declared_in: str, name: str, make: Any) -> tuple[Any, Any, Any]:
            field = find(declared_in).getDeclaredField(name)
            field.setAccessible(True)
            return find(module).getField("MODULE$").get(None), field, make

        simplifier = "main.scala.scienceworld.runtime.SimplifierProcessor$"
        buffer = jvm.scala.collection.mutable.ArrayBuffer
        self.slots = {
            "generator": slot("scala.util.Random$", "scala.util.Random", "self", jvm.java.util.Random),
            "simplifications": slot(simplifier, simplifier, "simplifications", buffer),
        }
        self.ids = jvm.util.UniqueIdentifier
        self.set_ids = getattr(self.ids, "count_$eq")


class Jvm:
    """One ScienceWorld JVM process and its gateway, shared by the engines started in it.

    The simulator keeps three things in static fields that all the worlds of a JVM share: the
    object id counter (reset by a task load, advanced by every object made, and the order in
    which a room lists its contents), the random generator (seeded by a task load, drawn on by
    steps: bees, plant genetics, ambiguous referents) and the simplifications in force. So the
    engines of one JVM take turns (`turn`): one call at a time, and when the turn changes hands
    the JVM is given the next engine's counter, its own generator and its own list of
    simplifications (four gateway calls; none while one engine calls alone). Each engine then
    sees exactly what it would see in a JVM of its own."""

    def __init__(self, heap: str | None = "384m", flags: tuple[str, ...] = ENGINE_FLAGS, cds: bool = True):
        global _starts
        archive, self._dump = _archive_flags() if cds else ([], None)
        self.heap = heap
        self.java_options = ([f"-Xmx{heap}"] if heap else []) + list(flags) + archive
        started = time.perf_counter()
        port, proc = launch_gateway(
            classpath=JAR_PATH,
            javaopts=self.java_options,
            die_on_exit=True,
            cwd=BASEPATH,
            return_proc=True,
            java_path=_java(),
        )
        launched = time.perf_counter()
        self.gateway = JavaGateway(
            gateway_parameters=GatewayParameters(auto_field=True, port=port),
            callback_server_parameters=CallbackServerParameters(port=0, daemonize=True),
            java_process=proc,
        )
        callback_port = self.gateway.get_callback_server().get_listening_port()
        java_server = self.gateway.java_gateway_server
        java_server.resetCallbackClient(java_server.getCallbackClient().getAddress(), callback_port)
        #: wall seconds of the start: JVM up to its gateway, Python connected
        self.phases = {"jvm": launched - started, "connect": time.perf_counter() - launched}
        with _starts_lock:
            _starts += 1
        self._lock = _TurnLock()
        self._holder: Engine | None = None  # the engine whose state the static fields hold
        self._statics: _Statics | None = None
        self.engines = 0  # engines started here and not closed (or being built)
        self._closed = False

    @property
    def pid(self) -> int:
        return self.gateway.java_process.pid

    def alive(self) -> bool:
        return not self._closed and self.gateway.java_process.poll() is None

    @contextmanager
    def turn(self, engine: Engine) -> Iterator[None]:
        """Hold the JVM for one call of `engine`, with `engine`'s static state in place."""
        with self._lock:
            if self._holder is not engine:
                self._hand_over(engine)
            yield

    def _hand_over(self, engine: Engine) -> None:
        held, self._holder = self._holder, engine
        if held is None and self._statics is None:
            return  # the JVM's first engine: the static fields are its own as they are
        statics = self._statics = self._statics or _Statics(self.gateway)
        if held is not None:
            held.saved_ids = statics.ids.count()
            for name, (module, field, _) in statics.slots.items():
                if name not in held.own:  # the JVM's own objects stay with the engine that used them
                    held.own[name] = field.get(module)
        for name, (module, field, make) in statics.slots.items():
            if name not in engine.own:  # fresh: seeded, or filled, by the engine's first task load
                engine.own[name] = make()
            field.set(module, engine.own[name])
        if engine.saved_ids is not None:
            statics.set_ids(engine.saved_ids)

    def reserve(self) -> int:
        """Count an engine about to be built here; returns the count (1: the JVM's first engine,
        since a JVM stops with its last)."""
        with self._lock:
            self.engines += 1
            return self.engines

    def release(self, engine: Engine) -> None:
        """`engine` is closed; the JVM stops with its last engine."""
        with self._lock:
            if self._holder is engine:
                self._holder = None
            self.engines -= 1
            last = self.engines <= 0
        if last:
            self.close()

    def close(self) -> None:
        """Stop the JVM (waiting for it when it writes the class-data archive)."""
        if self._closed:
            return
        self._closed = True
        proc = self.gateway.java_process
        try:
            self.gateway.shutdown()
            if proc.poll() is None:  # py4j's launcher exits on a newline on its stdin
                proc.stdin.write(b"\n")
                proc.stdin.flush()
        except Exception:  # noqa: BLE001 - the JVM may already be gone at interpreter exit
            pass
        if self._dump is not None:
            _finish_archive(proc, *self._dump, self.java_options)
