#!/usr/bin/env bash
# Set up a fresh machine: a virtual environment at .venv with the project and its
# test extras and the body cue's keypoint models, plus Debian's Chromium for the browser tests (skipped when present).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1; then
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
    else
        echo "note: Chromium not found; the browser tests will be skipped (apt-get install chromium)" >&2
    fi
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip
.venv/bin/pip install -q -e '.[test,body]'
# The project's own modules compiled now (an editable install is not compiled by pip): iag-explore then starts
# without compiling them, also where PYTHONDONTWRITEBYTECODE keeps Python from caching them itself.
.venv/bin/python -m compileall -q iag explorer >/dev/null
