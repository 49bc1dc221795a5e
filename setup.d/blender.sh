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
BPY_SPEC="${MI_CLAYGS_BPY:-bpy==5.0.1}"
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

# A Python 3.11 for the venv: the main one if it is 3.11, else pyenv's, else python3.11 on PATH.
BASE=""
for cand in "$PYTHON" /root/.pyenv/versions/3.11.7/bin/python3 python3.11; do
    if command -v "$cand" >/dev/null 2>&1 && \
       "$cand" -c 'import sys; raise SystemExit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        BASE="$cand"; break
    fi
done
if [ -z "$BASE" ]; then
    echo "setup.d/blender.sh: bpy 5.0 needs Python 3.11; none found (install python3.11, or set PYTHON)" >&2
    exit 2
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup.d/blender.sh: creating $VENV with $BASE"
    mkdir -p "$(dirname "$VENV")"
    "$BASE" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c 'import bpy' >/dev/null 2>&1; then
    echo "setup.d/blender.sh: pip install $BPY_SPEC 'numpy<2' (about 400 MB)"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "numpy<2" "$BPY_SPEC"
fi
"$VENV/bin/python" -c 'import bpy; print("setup.d/blender.sh: Blender", bpy.app.version_string, "in", __import__("sys").executable)'
