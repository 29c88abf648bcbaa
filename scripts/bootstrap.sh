#!/usr/bin/env bash
# Make this checkout ready to run: system libLLVM for Mitsuba's fast CPU variant,
# a virtual environment in .venv, and the pinned packages of constraints.txt.
# Safe to run any number of times: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${ENDOSIM_VENV:-.venv}
PY=${PYTHON:-python3}

# --- libLLVM >= 16 (drjit 1.5 aborts the process with Debian's 14 or 15) -------------
have_llvm16() {
    local v
    for v in $( (ldconfig -p 2>/dev/null | grep -o 'libLLVM[-.a-z]*[0-9][0-9]*' ; ls /usr/lib/*/libLLVM* /usr/lib/llvm-*/lib/libLLVM* 2>/dev/null) \
                | grep -o 'LLVM[-.a-z]*[0-9][0-9]*' | grep -o '[0-9][0-9]*$' | sort -u); do
        [ "$v" -ge 16 ] && return 0
    done
    return 1
}
if ! have_llvm16; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "bootstrap: installing libllvm19 for Mitsuba's fast CPU variant (apt-get)"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
    else
        echo "bootstrap: libLLVM >= 16 not found; rendering will fall back to the slow scalar_rgb variant." >&2
        echo "bootstrap: to get the fast one, run as root: apt-get update && apt-get install libllvm19" >&2
    fi
fi

# --- virtual environment and pinned packages ------------------------------------------
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
stamp="$VENV/.endosim-installed"
# what is installed follows the pins, the extras (pyproject.toml) and the extras named here
want=$(cat pyproject.toml constraints.txt scripts/bootstrap.sh | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "bootstrap: installing pinned packages into $VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -c constraints.txt -e ".[train,test,view,sfm]"
    echo "$want" > "$stamp"
fi
