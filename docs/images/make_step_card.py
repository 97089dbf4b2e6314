"""Make `docs/images/step-card.png`: one step of the trajectory viewer, as the docs' front page shows it.

    python docs/images/make_step_card.py [--out docs/images/step-card.png] [--keep DIR] [--force]

No key, no network, no LM. In a scratch folder (`--keep DIR` keeps it) the script writes one
generated ALFWorld game (fixed seed and task type), annotates its expert path with `react+evu`
and the env annotator (`evu annotate --annotator env`: the Expectation, Verification and Belief
State of every step come from the env's true state), renders the run with the viewer (what `evu
view RUN --out page.html` writes) and opens the episode in headless Chromium (Debian's
`chromium`). It finds the step card (`article.step[data-step=N]`), reads its box and HTML over
the DevTools protocol, and writes a PNG clipped to that card.

The step shown is the first one whose verification confirms progress on the task (`now done:`),
else the first after the start that has all three EVU fields.

The PNG carries a text chunk naming this script. The script replaces a file that carries it (its
own earlier output) and refuses any other existing file unless `--force`, so a hand-made picture
at the same path is never overwritten by accident.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from evu_programs.records import EpisodeRecord

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "step-card.png"
#: The game: one generated train game of this type and seed (the same arguments write the same game).
TASK_TYPE = "pick_heat_then_place_in_recep"
SEED = 3
#: CSS pixels of the browser window, and device pixels per CSS pixel in the PNG.
VIEWPORT = (800, 1000)
SCALE = 2
#: Space kept around the card in the clip, in CSS pixels.
MARGIN = 6
#: The PNG text chunk that marks this script's output.
MARK_KEY = "Software"
MARK_VALUE = "evu-programs docs/images/make_step_card.py"
#: The field labels a card must show (the viewer's labels of expectation, verification, belief_state).
EVU_FIELDS = ("expectation", "verification", "belief_state")


class CardError(Exception):
    """A step card could not be made; the message is one line for the user."""


@dataclass(frozen=True)
class StepCard:
    """What was shot: the PNG, the card's HTML as the browser drew it, and where it came from."""

    png: Path
    html: str
    step: int
    action: str
    fields: dict[str, str]
    size: tuple[int, int]
    run_dir: Path
    page: Path


def pick_step(fields_by_step: list[dict[str, str]]) -> int:
    """The index of the step to show: the first whose verification confirms progress, else the
    first after the start with all three EVU fields filled, else the last step."""
    if not fields_by_step:
        raise CardError("the annotated episode has no steps")
    for t, fields in enumerate(fields_by_step):
        verification = fields.get("verification", "")
        if verification.startswith("confirmed") and "now done:" in verification:
            return t
    for t, fields in enumerate(fields_by_step[1:], start=1):
        if all(fields.get(name) for name in EVU_FIELDS):
            return t
    return len(fields_by_step) - 1


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the duration, then restore them as they were."""
    before = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def make_run(work: Path) -> tuple[Path, EpisodeRecord]:
    """Generate the game and annotate it with the env annotator into `work/run`: the run folder
    and its one episode."""
    import evu_programs as evu
    from evu_programs.envs.alfworld.generate import generate_games

    games = work / "games"
    generate_games(games, per_type=1, seed=SEED, split="train", task_types=[TASK_TYPE])
    settings = {"ALFWORLD_DATA": str(games), "EVU_CATALOGUE_DIR": str(work / "catalogue")}
    with _environment(settings):
        result = evu.annotate(
            "react+evu", env="alfworld", split="train", annotator="env", out=work / "run", limit=1
        )
    if not result.kept:
        raise CardError(f"the expert path of the generated {TASK_TYPE} game was dropped: {result.dropped}")
    return result.out, result.kept[0]


class DevTools:
    """A headless Chromium driven over `--remote-debugging-pipe` (JSON messages ended by NUL on
    fds 3 and 4), with one page attached: enough to load a page, find an element and shoot it."""

    def __init__(self, binary: str, timeout: float = 60.0):
        self.timeout = timeout
        self._profile = tempfile.TemporaryDirectory(prefix="evu-step-card-")
        to_browser, self._write_fd = os.pipe()
        self._read_fd, from_browser = os.pipe()

        def wire() -> None:  # in the child: the protocol's two descriptors
            os.dup2(to_browser, 3)
            os.dup2(from_browser, 4)

        command = [
            binary, "--headless", "--disable-gpu", "--no-first-run", "--disable-extensions",
            "--hide-scrollbars", "--mute-audio", "--remote-debugging-pipe",
            f"--user-data-dir={self._profile.name}", f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
            "about:blank",
        ]  # fmt: skip
        if os.geteuid() == 0:  # Chromium refuses to run as root inside its sandbox
            command.insert(1, "--no-sandbox")
        self._process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),
            preexec_fn=wire,
        )
        os.close(to_browser)
        os.close(from_browser)
        self._buffer = b""
        self._next_id = 0
        self._events: list[dict[str, Any]] = []
        self.session = ""
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next((t for t in targets if t["type"] == "page"), None)
        target = page["targetId"] if page else self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]

    def _read_message(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise CardError(f"chromium did not answer within {self.timeout:.0f} s")
            ready, _, _ = select.select([self._read_fd], [], [], left)
            if ready:
                chunk = os.read(self._read_fd, 1 << 16)
                if not chunk:
                    raise CardError("chromium closed its DevTools pipe (it exited)")
                self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send one command (to the attached page once there is one) and return its result."""
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params}
        if self.session:
            message["sessionId"] = self.session
        os.write(self._write_fd, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise CardError(f"chromium refused {method}: {reply['error'].get('message')}")
                return reply.get("result", {})
            if "method" in reply:
                self._events.append(reply)

    def wait_for(self, event: str) -> dict[str, Any]:
        """The first `event` of the attached page not yet consumed, waiting for it if need be."""
        deadline = time.monotonic() + self.timeout
        while True:
            for k, seen in enumerate(self._events):
                if seen["method"] == event and seen.get("sessionId") == self.session:
                    return self._events.pop(k).get("params", {})
            self._events.append(self._read_message(deadline))

    def close(self) -> None:
        """End the browser and remove its profile."""
        try:
            self.session = ""
            self.call("Browser.close")
        except (CardError, OSError):
            pass
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        for fd in (self._read_fd, self._write_fd):
            os.close(fd)
        self._profile.cleanup()


def shoot_card(page: Path, step: int, binary: str | None = None) -> tuple[bytes, str]:
    """Open the viewer page at its first episode and return (PNG bytes, outer HTML) of the card of
    step index `step` (the viewer numbers it step + 1)."""
    from evu_programs.testing.browser import Chromium, file_url

    devtools = DevTools(binary or Chromium().binary)
    try:
        devtools.call("Page.enable")
        devtools.call(
            "Emulation.setDeviceMetricsOverride",
            width=VIEWPORT[0],
            height=VIEWPORT[1],
            deviceScaleFactor=SCALE,
            mobile=False,
        )
        devtools.call("Page.navigate", url=file_url(page, "ep=0.0"))
        devtools.wait_for("Page.loadEventFired")
        root = devtools.call("DOM.getDocument", depth=0)["root"]["nodeId"]
        selector = f'#detail article.step[data-step="{step + 1}"]'
        node = devtools.call("DOM.querySelector", nodeId=root, selector=selector)["nodeId"]
        if not node:
            raise CardError(f"the viewer page shows no {selector}")
        html = devtools.call("DOM.getOuterHTML", nodeId=node)["outerHTML"]
        quad = devtools.call("DOM.getBoxModel", nodeId=node)["model"]["border"]
        xs, ys = quad[0::2], quad[1::2]
        clip = {
            "x": max(min(xs) - MARGIN, 0),
            "y": max(min(ys) - MARGIN, 0),
            "width": max(xs) - min(xs) + 2 * MARGIN,
            "height": max(ys) - min(ys) + 2 * MARGIN,
            "scale": 1,
        }
        shot = devtools.call("Page.captureScreenshot", format="png", clip=clip, captureBeyondViewport=True)
    finally:
        devtools.close()
    return base64.b64decode(shot["data"]), html


def is_ours(path: Path) -> bool:
    """Whether `path` is a PNG this script wrote (it carries the script's text chunk)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return image.format == "PNG" and image.info.get(MARK_KEY) == MARK_VALUE
    except (OSError, UnidentifiedImageError):
        return False


def write_png(data: bytes, out: Path) -> tuple[int, int]:
    """Write the screenshot to `out` with this script's mark; its size in pixels."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    info.add_text(MARK_KEY, MARK_VALUE)
    with Image.open(io.BytesIO(data)) as image:
        image.load()
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = out.with_name(f".{out.name}.partial")
        image.save(partial, format="PNG", pnginfo=info, optimize=True)
        partial.replace(out)
        return image.size


def make_step_card(out: Path = DEFAULT_OUT, work: Path | None = None, *, force: bool = False) -> StepCard:
    """Run the whole chain into `work` (a temporary folder when None) and write the PNG to `out`."""
    out = Path(out)
    if out.is_dir():
        raise CardError(f"{out} is a directory: give the picture a file name, e.g. {out / 'step-card.png'}")
    if out.exists() and not force and not is_ours(out):
        raise CardError(f"{out} exists and was not written by this script; pass --force to replace it")
    if work is None:
        with tempfile.TemporaryDirectory(prefix="evu-step-card-") as scratch:
            return make_step_card(out, Path(scratch), force=force)
    from evu_programs.view import write_report

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    run_dir, record = make_run(work)
    step = pick_step([s.fields for s in record.trajectory])
    page = write_report([run_dir], work / "view.html", title="EVU trajectories", overwrite=True)
    data, html = shoot_card(page, step)
    size = write_png(data, out)
    chosen = record.trajectory[step]
    return StepCard(out, html, step, chosen.action, dict(chosen.fields), size, run_dir, page)


def main(argv: list[str] | None = None) -> int:
    """Command line: make the picture, print what was shot; a one-line message on failure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG to write")
    parser.add_argument("--keep", type=Path, default=None, help="keep the game, run and page in DIR")
    parser.add_argument("--force", action="store_true", help="replace a file this script did not write")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(HERE.parents[1]))  # the checkout's package, when not installed
    from evu_programs.errors import EvuError

    try:
        card = make_step_card(args.out, args.keep, force=args.force)
    except (CardError, EvuError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"make_step_card: {message}", file=sys.stderr)
        return 1
    width, height = card.size
    print(f"wrote {card.png} ({width} x {height} px): step {card.step + 1}, action {card.action!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
