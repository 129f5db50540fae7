#!/usr/bin/env bash
# Creates .venv and installs the project into it, with the system library
# that open3d's wheel needs at import (libusb-1.0).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing libusb-1.0-0 (needed by open3d)"
        export DEBIAN_FRONTEND=noninteractive
        if ! { apt-get update -qq && apt-get install -y -qq libusb-1.0-0; } >/tmp/primo-apt.log 2>&1; then
            cat /tmp/primo-apt.log >&2
            echo "setup: could not install libusb-1.0-0; run: apt-get install libusb-1.0-0" >&2
            exit 1
        fi
    else
        echo "setup: open3d needs the system library libusb-1.0; run: sudo apt-get install libusb-1.0-0" >&2
        exit 1
    fi
fi

# Headless Chromium for the browser test of `primo edit` (tests/test_edit.py
# skips without it); not needed to run primo, so a failure only warns.
if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing chromium (for the browser test of primo edit; log: /tmp/primo-apt-chromium.log)"
        export DEBIAN_FRONTEND=noninteractive
        if ! { apt-get update -qq && apt-get install -y -qq chromium; } >/tmp/primo-apt-chromium.log 2>&1; then
            echo "setup: could not install chromium (see /tmp/primo-apt-chromium.log); the browser test will skip" >&2
        fi
    else
        echo "setup: the browser test of primo edit needs chromium; run: sudo apt-get install chromium"
    fi
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($PY --version)"
    "$PY" -m venv .venv
fi
stamp=.venv/.primo-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "setup: installing primo and its dependencies into .venv (log: .venv/setup.log)"
    log=.venv/setup.log
    if ! { .venv/bin/python -m pip install --upgrade pip "setuptools>=77" \
           && .venv/bin/python -m pip install -e '.[fast,geodesic,export,edit,test]'; } >"$log" 2>&1; then
        tail -n 30 "$log" >&2
        echo "setup: pip install failed; the whole log is in $log" >&2
        exit 1
    fi
    .venv/bin/python -c "import primo, embedding, open3d, pymeshlab, nlopt, igl"
    touch "$stamp"
fi

# Bytecode for primo's own modules: pip compiles what it installs, but not an
# editable install's sources, and Python writes none itself where
# PYTHONDONTWRITEBYTECODE is set; compiling them every run costs 0.2 s of each
# command's start-up. Only files whose source changed are compiled again.
.venv/bin/python -m compileall -q primo embedding >/dev/null
