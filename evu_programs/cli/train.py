"""`evu train-sft`: fine-tune a small model on exported traces, offline on the CPU; `evu export-gguf`:
write a checkpoint as a GGUF file the embedded llama.cpp serves (`--model gguf:FILE`)."""

# No `from __future__ import annotations`: `takes_config` hands typer these annotations as
# objects, which string annotations would not resolve to.

import contextlib
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from evu_programs.cli.errors import user_errors
from evu_programs.cli.options import takes_config
from evu_programs.errors import EvuError
from evu_programs.train.sft_config import SftConfig

__all__ = ["export_gguf_command", "train_sft_command"]


def _claim_checkpoint_folder(out: Path, overwrite: bool) -> Path:
    """The folder to train into. An absent or empty OUT is used as it is. With --overwrite, an
    earlier checkpoint of ours (it has train_config.json) is replaced only once the new one is
    complete: training goes to a staging folder beside it (`_swapped_in` swaps them), so
    a failed or stopped run leaves the old checkpoint as it was. Anything else is refused."""
    from evu_programs.fileio import claim_output

    if out.exists() and not out.is_dir():
        raise EvuError(f"--out {out} is a file: give a new folder for the checkpoint")
    claim_output(out, overwrite=overwrite, ours=lambda p: not any(p.iterdir()))
    if not (out.is_dir() and any(out.iterdir())):
        return out
    if not (out / "train_config.json").is_file():  # --overwrite was given, but not for this
        raise EvuError(f"--out {out} holds files that are not a train-sft checkpoint: left as they are")
    staging = _staging_of(out, overwrite)
    shutil.rmtree(staging, ignore_errors=True)  # an earlier attempt's, by its name
    return staging


def _staging_of(out: Path, overwrite: bool) -> Path:
    """The folder the first process trains into (`_claim_checkpoint_folder`), found without
    touching anything: what the other processes of a launched run pass as theirs."""
    ours = overwrite and out.is_dir() and (out / "train_config.json").is_file()
    return out.with_name(f".{out.name}.training") if ours else out


@contextlib.contextmanager
def _swapped_in(out: Path, target: Path) -> Iterator[None]:
    """Around the training into `target`: once it finished, the new checkpoint replaces the one
    at `out`; when it did not, the staging folder goes and the old checkpoint stays. A no-op
    when `target` is `out` itself."""
    try:
        yield
    except BaseException:
        if target != out:
            shutil.rmtree(target, ignore_errors=True)
        raise
    if target != out:
        shutil.rmtree(out)
        target.rename(out)


def _progress(steps: int | None) -> tuple[Progress, Callable[[Any], None]]:
    """A progress bar over the training steps, and the `on_step` callback that moves it."""
    progress = Progress(
        TextColumn("training"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    )
    bar = progress.add_task("train", total=steps, loss="-")

    def stepped(point: Any) -> None:
        progress.update(bar, completed=point.step, loss=f"{point.loss:.4f}")

    return progress, stepped


@user_errors
@takes_config(SftConfig, exclude=("data",))
def train_sft_command(
    data: Annotated[Path, typer.Argument(help="JSONL from `evu export --format messages|prompt-completion`")],
    *,
    given: dict[str, Any],
    out: Annotated[Path, typer.Option(help="new folder for the checkpoint, tokenizer and loss log")],
    overwrite: Annotated[
        bool, typer.Option(help="replace OUT when it holds an earlier train-sft checkpoint")
    ] = False,
    resume: Annotated[
        bool,
        typer.Option(help="continue the unfinished run in OUT from its last checkpoint (--checkpoint-every)"),
    ] = False,
) -> None:
    """Train on DATA (assistant tokens only) and write a checkpoint that `--model hf:OUT` runs."""
    from evu_programs.train.distributed import is_main_process
    from evu_programs.train.sft import sft_config, train_sft

    config = sft_config(data, **given)  # bad settings fail before OUT is touched
    if resume and overwrite:
        raise EvuError("--resume continues the run in OUT; --overwrite replaces it: give one")
    if not is_main_process():  # a launched run's other processes: train, write and print nothing
        train_sft(config=config, out=out if resume else _staging_of(out, overwrite), resume=resume)
        return
    target = out if resume else _claim_checkpoint_folder(out, overwrite)
    progress, stepped = _progress(None if config.epochs else config.steps)  # epochs: steps unknown yet
    with progress, _swapped_in(out, target):
        result = train_sft(config=config, out=target, on_step=stepped, resume=resume)
    first, last = (result.losses[0], result.losses[-1]) if result.losses else (float("nan"),) * 2
    print(
        f"trained {result.config.samples} samples ({result.config.dropped_too_long} dropped as too long), "
        f"{len(result.losses)} steps in {result.seconds:.0f} s ({result.config.precision}), "
        f"loss {first:.4f} -> {last:.4f}"
    )
    print(f"checkpoint: {out}  (run it with: evu run --model hf:{out} --constrain none)")


@user_errors
def export_gguf_command(
    checkpoint: Annotated[
        Path, typer.Argument(help="a Llama checkpoint folder (train-sft's OUT, or a base)")
    ],
    out: Annotated[Path, typer.Option(help="the GGUF file to write")],
    dtype: Annotated[str, typer.Option(help="f16, f32, q8_0, q5_0 or q4_0")] = "f16",
    overwrite: Annotated[bool, typer.Option(help="replace OUT even when it is not a GGUF of ours")] = False,
) -> None:
    """Write CHECKPOINT as one GGUF file; run it on llama.cpp with `--model gguf:OUT`."""
    from evu_programs.lm.gguf_export import hf_to_gguf

    path = hf_to_gguf(checkpoint, out, dtype=dtype, overwrite=overwrite)
    size = path.stat().st_size / 1e6
    print(f"wrote {path} ({size:.1f} MB, {dtype}); run it with: evu run --model gguf:{path}")
