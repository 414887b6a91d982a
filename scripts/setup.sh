#!/usr/bin/env bash
# One-command set-up: creates .venv and installs ttrl with its dev tools and the Hydra
# sweep launchers (joblib, submitit) that experiments/reproduce.py uses.
# torch is installed first and pinned so pip takes the CPU build that lies on
# these machines' disk instead of downloading a CUDA build (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
"$PY" -m venv .venv
.venv/bin/python -m pip install --upgrade pip >/dev/null
.venv/bin/python -m pip install "torch==${TTRL_TORCH_VERSION:-2.13.0}"
.venv/bin/python -m pip install -e ".[dev,sweep]"
.venv/bin/python -c "import ttrl, torch, torchrl, pybullet, pytorch_kinematics; print('ttrl', ttrl.__version__, 'torch', torch.__version__, 'torchrl', torchrl.__version__)"
