"""The local training loop: SFT on exported traces with TRL, offline on the CPU.

    result = train_sft("export.jsonl", out="ckpt/sft", base_model="smollm2-135m", steps=30)
    evu.run("react+evu", env="scienceworld", model=result.model, constrain="none", out="runs/sft")

`train_sft` and `read_sft_data` import no heavy package until called."""

from evu_programs.train.base import BASE_MODELS, prepare_base_model
from evu_programs.train.data import FORMATS, SFTData, read_sft_data
from evu_programs.train.grpo_config import GRPOSettings
from evu_programs.train.precision import PRECISIONS, PrecisionChoice, native_bf16, resolve_precision
from evu_programs.train.sft import TrainConfig, TrainResult, build_trainer, train_sft
from evu_programs.util.lazy import lazy_attributes

__all__ = [
    "BASE_MODELS",
    "FORMATS",
    "GRPOPoint",
    "GRPOResult",
    "GRPOSettings",
    "PRECISIONS",
    "PrecisionChoice",
    "SFTData",
    "TrainConfig",
    "TrainResult",
    "build_trainer",
    "native_bf16",
    "prepare_base_model",
    "read_sft_data",
    "resolve_precision",
    "train_grpo",
    "train_sft",
]

# the GRPO loop imports DSPy and the program: loaded on first use
__getattr__, __dir__ = lazy_attributes(
    __name__, dict.fromkeys(("GRPOPoint", "GRPOResult", "train_grpo"), "evu_programs.train.grpo"), __all__
)
