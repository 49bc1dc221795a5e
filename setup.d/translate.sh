#!/usr/bin/env bash
# Image-to-clay models: training and exporting the compact translator (mi-claygs-translate train),
# diffusion models (mi_claygs.clay.diffusion, mi-claygs-translate, mi-claygs-finetune):
# torch's CPU build first, pinned (on this project's machines `pip install torch==2.13.0` takes the
# CPU wheel; a bare `torch` requirement on Linux pulls several GB of CUDA libraries), then the
# translate extra (diffusers, peft, transformers, safetensors). On a GPU machine install the CUDA
# build of torch yourself before running this. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if ! "$PYTHON" -c "import torch" 2>/dev/null; then
    "$PYTHON" -m pip install -q --disable-pip-version-check "torch==2.13.0"
fi
"$PYTHON" -m pip install -q --disable-pip-version-check -e ".[translate]"
"$PYTHON" -c "import torch, onnx, diffusers, peft; print('setup.d/translate.sh: torch', torch.__version__, 'onnx', onnx.__version__, 'diffusers', diffusers.__version__, 'peft', peft.__version__)"
