#!/usr/bin/env bash
# Set up evsort in ./.venv from this repository's own files.
#   bash packaging/setup.sh        # the product, GUI and viewer included
#   bash packaging/setup.sh dev    # plus test tools and the peer libraries benchmarks compare against
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
"$PY" - <<'PYEOF'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"evsort needs Python >= 3.11, this is {sys.version.split()[0]}; set PYTHON=/path/to/python3.11")
PYEOF
[ -x .venv/bin/python ] || "$PY" -m venv .venv
PIP=(.venv/bin/python -m pip install --disable-pip-version-check -q)
"${PIP[@]}" --upgrade "pip>=24" "setuptools>=69" wheel
extras="gui,viz,dist"
if [ "${1:-}" = "dev" ]; then extras="$extras,dev,bench"; fi
"${PIP[@]}" -e ".[$extras]"
echo "evsort installed in $(pwd)/.venv (extras: $extras)"
