"""Torch dtypes by our short names, and the GPU's bf16 check, for every floor that loads weights.

`train.precision` (what a trainer computes in) and `lm.hf` (what a checkpoint generates in) both
name dtypes `fp32`, `bf16` and `fp16`; this is the one table that maps them to torch, so the two
can never disagree. Torch is imported only when a function is called."""

from __future__ import annotations

from typing import Any, Literal, get_args

__all__ = ["DTYPE_NAMES", "DtypeName", "cuda_bf16", "torch_dtype"]

DtypeName = Literal["fp32", "bf16", "fp16"]
DTYPE_NAMES: tuple[str, ...] = get_args(DtypeName)


def torch_dtype(name: str) -> Any:
    """The torch dtype called `name` (`fp32`, `bf16` or `fp16`); another name is a `KeyError`."""
    import torch

    return {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[name]


def cuda_bf16() -> bool:
    """True when torch sees a GPU and that GPU computes bf16 (`torch.cuda.is_bf16_supported`)."""
    import torch

    return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
