#!/usr/bin/env bash
# Installs everything mi_claygs needs on a fresh Debian/Ubuntu machine (idempotent):
# Debian's libLLVM 19 (Dr.Jit 1.5 aborts on the default LLVM 14/15) and the package
# with its test and plotting extras, editable, into the current Python (the console scripts
# mi-claygs-optimize, -evaluate, -synth and -render with it).
#
# Optional extras: `bash setup.sh --with blender,notebooks,translate` (or `--with all`) also runs
# setup.d/NAME.sh for each NAME: Blender for validation, Jupyter for the notebooks, torch and
# diffusers for image-to-clay translation. Each of those scripts is idempotent too.
set -euo pipefail
cd "$(dirname "$0")"

EXTRAS=""
while [ $# -gt 0 ]; do
    case "$1" in
        --with) EXTRAS="${2:?setup.sh: --with needs a list, e.g. --with blender,notebooks}"; shift 2 ;;
        --with=*) EXTRAS="${1#--with=}"; shift ;;
        -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
        *) echo "setup.sh: unknown option '$1' (known: --with blender,notebooks,translate|all)" >&2; exit 2 ;;
    esac
done
if [ "$EXTRAS" = all ]; then
    EXTRAS="$(cd setup.d 2>/dev/null && for f in *.sh; do [ -f "$f" ] && printf "%s," "${f%.sh}"; done || true)"
fi
for name in ${EXTRAS//,/ }; do
    if [ ! -f "setup.d/$name.sh" ]; then
        echo "setup.sh: unknown extra '$name' (known: $(cd setup.d 2>/dev/null && ls *.sh 2>/dev/null | sed "s/\.sh$//" | paste -sd" " - || true))" >&2
        exit 2
    fi
done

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
for name in ${EXTRAS//,/ }; do
    echo "setup.sh: extra '$name'"
    PYTHON="$PYTHON" bash "setup.d/$name.sh"
done
