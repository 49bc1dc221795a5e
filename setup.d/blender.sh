#!/usr/bin/env bash
# Blender for `mi-claygs-validate` and `mi-claygs-synth --renderer blender` (idempotent).
#
# Blender's Python module `bpy` (PyPI, 5.0.x) needs its own Python (3.11) and numpy < 2, so it
# goes into its own virtual environment, by default $HOME/.cache/mi_claygs/blender-venv
# (MI_CLAYGS_BLENDER_VENV overrides it). `mi-claygs-validate --blender auto` looks there first,
# then for a `blender` executable on PATH. Also installs the system libraries bpy loads and
# Debian's blender-data (the CC0 Poly Haven HDRIs the evidence scenes use).
#
#   bash setup.sh --with blender           # or: bash setup.d/blender.sh
#   mi-claygs-validate --setup-blender     # runs this script
set -euo pipefail

VENV="${MI_CLAYGS_BLENDER_VENV:-$HOME/.cache/mi_claygs/blender-venv}"
PYTHON="${PYTHON:-python3}"

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
# Libraries bpy's wheel links against (X11 client libs even headless) and the HDRIs.
PKGS="libxrender1 libxxf86vm1 libxfixes3 libxi6 libxkbcommon0 libsm6 libgl1 libegl1 libxext6 libx11-6 blender-data"
missing=""
for p in $PKGS; do
    dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "setup.d/blender.sh: installing Debian packages:$missing"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi

# The venv and bpy: the same code as `mi-claygs-validate --setup-blender` (idempotent).
MI_CLAYGS_BLENDER_VENV="$VENV" "$PYTHON" -m mi_claygs.validate --setup-blender
