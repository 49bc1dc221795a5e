#!/usr/bin/env bash
# Installs everything mi_claygs needs on a fresh Debian/Ubuntu machine (idempotent):
# Debian's libLLVM 19 (Dr.Jit 1.5 aborts on the default LLVM 14/15) and the package
# with its test and plotting extras, editable, into the current Python (the console scripts
# mi-claygs-optimize, -evaluate, -synth and -render with it).
set -euo pipefail
cd "$(dirname "$0")"

if ! ls /usr/lib/*-linux-gnu/libLLVM*.so* 2>/dev/null | grep -Eq 'libLLVM(-|\.so\.)(1[6-9]|2[0-9])'; then
    SUDO=""
    if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
    echo "setup.sh: installing Debian's libllvm19"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null
fi

PYTHON="${PYTHON:-python3}"
"$PYTHON" -m pip install -q --disable-pip-version-check -e ".[test,plots]"
"$PYTHON" -c "import mi_claygs, os; print('setup.sh: mi_claygs', mi_claygs.__version__, 'with', os.environ['DRJIT_LIBLLVM_PATH'])"
