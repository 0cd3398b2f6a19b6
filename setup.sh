#!/usr/bin/env bash
# Create .venv and install mfpose with its test tools; safe to run again.
set -euo pipefail
cd "$(dirname "$0")"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints-ci.txt torch torchvision
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints-ci.txt -e '.[dev]'
