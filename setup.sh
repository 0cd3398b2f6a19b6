#!/usr/bin/env bash
# Create .venv and install mfpose with its test tools; safe to run again.
set -euo pipefail
cd "$(dirname "$0")"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints-ci.txt torch torchvision
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints-ci.txt -e '.[dev]'
# headless Chromium renders the HTML report in tests/evaluation/test_report.py (skipped without it)
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } ||
        echo "setup.sh: could not install chromium (not root?); the report's screenshot test will be skipped" >&2
fi
