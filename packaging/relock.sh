#!/usr/bin/env bash
# Rewrite packaging/constraints.txt from the versions installed in ./.venv
# (after `bash packaging/setup.sh dev --latest` and a green test run).
set -euo pipefail
cd "$(dirname "$0")/.."
head=$(sed -n '/^#/p' packaging/constraints.txt)
{
  printf '%s\n' "$head"
  # the CPU build's local label (+cpu) is dropped: `torch==2.13.0` matches it and stays installable elsewhere
  .venv/bin/python -m pip freeze --exclude-editable --disable-pip-version-check | grep -v '^evsort' | sed -E 's/^(torch==[0-9.]+)\+[a-z0-9]+$/\1/'
} > packaging/constraints.txt.new
mv packaging/constraints.txt.new packaging/constraints.txt
echo "packaging/constraints.txt: $(grep -vc '^#' packaging/constraints.txt) pins"
