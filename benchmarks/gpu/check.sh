#!/usr/bin/env bash
# The GPU check in one go: SFT (full and LoRA r16, with and without gradient checkpointing, bf16)
# and one GRPO step (G=6, LoRA r16, light env) through the product's trainers, on random-weight
# Qwen2.5-0.5B- and 1.5B-shaped models built offline, then generation through --model hf:DIR on
# the GPU; prints the steps/s, tokens/s and peak memory table and the generation line, and fails
# when a peak is more than 20% off benchmarks/train_memory.py's arithmetic or the generation did
# not run on the GPU (details: benchmarks/gpu/check.py). About 5-6 minutes on one H100 (an estimate:
# no card has run it yet).
#
#   bash benchmarks/gpu/check.sh [--wheels DIR] [check.py options]
#   bash benchmarks/gpu/check.sh --device cpu --size tiny          # the CPU half, as CI runs it
#   bash benchmarks/gpu/check.sh --json gpu-check.json             # also keep the rows
#
# The GPU host is offline and has torch, transformers, peft and accelerate. What it lacks travels
# with the repository as wheels (the repository is ~2.5 MB; the two must fit in 64 MiB),
# installed there without dependencies, so everything runs on the host's own versions, not on
# our pins.
#
# 1. Here, on a machine with the network and the host's Python version and platform:
#
#      python benchmarks/gpu/wheels.py > /tmp/gpu-wheels.txt
#      #   (exact: `pip freeze > host-freeze.txt` on the host, then --host-freeze host-freeze.txt;
#      #    add `--host ... datasets` if the host has datasets: its pyarrow alone is ~40 MB)
#      pip download --no-deps --only-binary=:all: -d benchmarks/gpu/wheels -r /tmp/gpu-wheels.txt
#      #   a package with no wheel for that platform: pip wheel --no-deps -w benchmarks/gpu/wheels NAME==V
#      du -sh benchmarks/gpu/wheels      # trl, dspy, litellm and their small dependencies
#
#    (the versions listed are the ones installed here, with which the CPU half passes; keep the
#    wheels folder out of commits.)
#
# 2. There, from the repository root: `bash benchmarks/gpu/check.sh`. It installs every wheel in
#    benchmarks/gpu/wheels (or --wheels DIR) with `pip install --no-index --no-deps`, this package
#    with `pip install --no-deps --no-build-isolation -e .` (editable, so the check measures this
#    checkout; setuptools comes from the host, or add its wheel and wheel's to the folder), checks
#    that every module the rows import is there (naming the first missing one), and runs
#    `python benchmarks/gpu/check.py --device cuda`. Nothing it runs reaches the network: the
#    hub, the datasets library and LiteLLM are told to stay offline.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/../.."
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 HF_DATASETS_OFFLINE=1 LITELLM_LOCAL_MODEL_COST_MAP=True
export TOKENIZERS_PARALLELISM=false

wheels=benchmarks/gpu/wheels
if [[ "${1:-}" == "--wheels" ]]; then
    wheels=$2
    shift 2
fi

if compgen -G "$wheels/*.whl" >/dev/null; then
    python -m pip install --quiet --no-index --no-deps "$wheels"/*.whl
fi
if ! python -c "import evu_programs.signatures" 2>/dev/null; then
    python -m pip install --quiet --no-deps --no-build-isolation -e . || {
        echo "check.sh: the editable install needs setuptools>=68 (and, below 70.1, wheel) on the host:" \
            "add their wheels to $wheels" >&2
        exit 1
    }
fi

python - <<'EOF'
import importlib
import sys

for name in ("torch", "transformers", "peft", "accelerate", "trl", "datasets", "dspy", "litellm",
             "pydantic", "jinja2", "diskcache", "evu_programs.train.sft", "evu_programs.train.grpo",
             "evu_programs.testing.lightenv", "evu_programs.lm.hf"):
    try:
        importlib.import_module(name)
    except ImportError as exc:
        sys.exit(f"check.sh: cannot import {name} ({exc}); add its wheel (benchmarks/gpu/wheels.py)")
EOF

exec python benchmarks/gpu/check.py "$@"  # --device cuda unless told otherwise
