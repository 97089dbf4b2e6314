"""Starting one ScienceWorld JVM: the command-line flags, and the class-data-sharing archive.

Of a JVM start (~2-3 s of CPU on this machine), most goes to loading and linking the
simulator's classes when its Python interface object is first built. An application
class-data-sharing (AppCDS) archive holds those classes pre-parsed: it is written once per
ScienceWorld jar and Java runtime into the cache directory by the first engine a process
starts (`-XX:ArchiveClassesAtExit`, dumped when that JVM exits), and every later JVM maps it
(`-XX:SharedArchiveFile`). A missing or stale archive only costs speed: the JVM checks it and
falls back to loading classes from the jar. `EVU_SW_CDS=0` turns the archive off."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from py4j.java_gateway import CallbackServerParameters, GatewayParameters, JavaGateway, launch_gateway
from scienceworld import ScienceWorldEnv  # this module is imported only when an engine is started
from scienceworld.constants import BASEPATH, JAR_PATH

__all__ = [
    "ENGINE_FLAGS",
    "Engine",
    "archive_file",
    "cache_root",
    "start_engine",
    "cds_enabled",
    "runtime_tag",
]

#: Flags for a server that lives for one process, measured in benchmarks/perf/sw_engine.py:
#: the C1 compiler only and the serial collector cut a start's CPU and memory (the C2
#: compiler and parallel collector threads do not pay back in a short life on few cores).
#: One identity hash for every object (`hashCode=2`) makes the engine list the members of a set
#: (the objects in a room, in a container) in insertion order: with the JVM's default hashes
#: the order changes from one task load to the next, so an engine that had loaded other tasks
#: before, e.g. one kept from an earlier run, showed the same state in another order (another
#: prompt, a cache miss). It costs ~30% more CPU per task load and ~10% per step here.
ENGINE_FLAGS: tuple[str, ...] = (
    "-XX:TieredStopAtLevel=1",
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


def runtime_tag() -> str:
    """Names the jar and the Java runtime an archive was written for (an archive of another
    runtime or jar would be refused by the JVM, so it gets another file name)."""
    from importlib.metadata import version

    java = os.path.realpath(shutil.which("java") or "java")
    jar = os.stat(JAR_PATH)
    try:
        java_mtime = os.stat(java).st_mtime_ns
    except OSError:
        java_mtime = 0
    digest = hashlib.sha1(f"{java}|{java_mtime}|{jar.st_size}|{jar.st_mtime_ns}".encode()).hexdigest()
    return f"{version('scienceworld')}-{digest[:10]}"


def archive_file() -> Path:
    """The AppCDS archive for the installed ScienceWorld jar and Java runtime."""
    return cache_root() / f"scienceworld-{runtime_tag()}.jsa"


def _claim_build(target: Path) -> Path | None:
    """A temporary path to dump the archive to, if this process may build it (one builder per
    machine at a time, marked by `<archive>.building`)."""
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


def _archive_flags() -> tuple[list[str], tuple[Path, Path] | None]:
    """JVM flags for the archive, and (temporary dump, archive) when this JVM builds it."""
    if not cds_enabled():
        return [], None
    target = archive_file()
    if target.is_file():
        return [f"-XX:SharedArchiveFile={target}", "-Xshare:auto"], None
    with _archive_lock:
        if target in _building:
            return [], None
        dump = _claim_build(target)
        if dump is None:
            return [], None
        _building.add(target)
    return [f"-XX:ArchiveClassesAtExit={dump}"], (dump, target)


def _finish_archive(proc, dump: Path, target: Path) -> None:  # noqa: ANN001
    """After the builder JVM exits: move its dump into place (or drop a partial one)."""
    try:
        proc.wait(timeout=60)
        if proc.returncode == 0 and dump.is_file() and dump.stat().st_size > 0:
            os.replace(dump, target)
    except Exception:  # noqa: BLE001 - an archive is an optimisation; never fail a close on it
        pass
    finally:
        dump.unlink(missing_ok=True)
        target.with_suffix(".building").unlink(missing_ok=True)
        with _archive_lock:
            _building.discard(target)


class Engine(ScienceWorldEnv):
    """`scienceworld.ScienceWorldEnv`, launched with our JVM flags (the package's own constructor
    takes none). Every method of the package's wrapper works on it."""

    def __init__(
        self, heap: str | None = "384m", flags: tuple[str, ...] = ENGINE_FLAGS, cds: bool = True
    ) -> None:
        archive, self._dump = _archive_flags() if cds else ([], None)
        options = ([f"-Xmx{heap}"] if heap else []) + list(flags) + archive
        self.java_options = options
        started = time.perf_counter()
        port, proc = launch_gateway(
            classpath=JAR_PATH, javaopts=options, die_on_exit=True, cwd=BASEPATH, return_proc=True
        )
        launched = time.perf_counter()
        self._gateway = JavaGateway(
            gateway_parameters=GatewayParameters(auto_field=True, port=port),
            callback_server_parameters=CallbackServerParameters(port=0, daemonize=True),
            java_process=proc,
        )
        callback_port = self._gateway.get_callback_server().get_listening_port()
        java_server = self._gateway.java_gateway_server
        java_server.resetCallbackClient(java_server.getCallbackClient().getAddress(), callback_port)
        connected = time.perf_counter()
        self.server = self._gateway.jvm.scienceworld.runtime.pythonapi.PythonInterface()
        ready = time.perf_counter()
        #: wall seconds of the start: JVM up to its gateway, Python connected, simulator built
        self.start_phases = {"jvm": launched - started, "connect": connected - launched,
                             "simulator": ready - connected}  # fmt: skip
        self.start_seconds = ready - started
        # the attributes the package's methods read
        self.lastStepScore = 0
        self.taskName = None
        self.envStepLimit = 10**9
        self.clear_run_histories()
        self.goldPathGenerated = False
        self._obj_tree_tempdir = tempfile.TemporaryDirectory()
        self._closed = False

    @property
    def pid(self) -> int:
        return self._gateway.java_process.pid

    def cpu_seconds(self) -> float:
        """CPU time the JVM has used so far (user + system, from /proc; 0 where unavailable)."""
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return 0.0

    def rss_mb(self) -> float:
        """Resident memory of the JVM in MB (0 where unavailable)."""
        try:
            for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        except (OSError, ValueError):
            pass
        return 0.0

    def close(self) -> None:
        """Stop the JVM (waiting for it when it writes the class-data archive)."""
        if self._closed:
            return
        self._closed = True
        proc = self._gateway.java_process
        try:
            super().close()
        except Exception:  # noqa: BLE001 - the JVM may already be gone at interpreter exit
            pass
        if self._dump is not None:
            _finish_archive(proc, *self._dump)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def start_engine(heap: str | None = "384m") -> Engine:
    """Start one ScienceWorld JVM with `-Xmx{heap}`, the engine flags and the CDS archive."""
    return Engine(heap)
