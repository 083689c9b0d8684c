#!/usr/bin/env bash
# Set up evsort in ./.venv from this repository's own files.
#   bash packaging/setup.sh              # the product: GUI, viewer, classifiers, cluster runs
#   bash packaging/setup.sh dev          # plus test tools and the peer libraries benchmarks compare against
#   bash packaging/setup.sh dev --latest # newest releases within pyproject.toml's ranges instead of the lock
#   bash packaging/setup.sh dev --oldest # the oldest releases the ranges admit (packaging/constraints-oldest.txt)
#   bash packaging/setup.sh --no-warmup  # skip compiling the kernels now (each command then compiles its own
#                                        # on its first run: 30-130 s); EVSORT_NO_WARMUP=1 does the same
# By default the exact versions of packaging/constraints.txt (what CI last passed with) are installed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
"$PY" - <<'PYEOF'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"evsort needs Python >= 3.11, this is {sys.version.split()[0]}; set PYTHON=/path/to/python3.11")
PYEOF
extras="gui,viz,dist,ml"
lock=(-c packaging/constraints.txt)
warmup=${EVSORT_NO_WARMUP:+no}
for arg in "$@"; do
  case "$arg" in
    dev) extras="$extras,dev,bench,bundle" ;;
    # newest releases, but torch stays on the lock's pin (a newer one pulls a multi-GB CUDA build)
    --latest) lock=(-c .venv/torch-pin.txt --upgrade --upgrade-strategy eager) ;;
    --oldest) lock=(-c packaging/constraints-oldest.txt) ;;
    --no-warmup) warmup=no ;;
    *) echo "setup.sh: unknown argument '$arg' (use: dev, --latest, --oldest, --no-warmup)" >&2; exit 2 ;;
  esac
done
# dev: Xvfb and the X libraries Qt's xcb platform plugin loads (the real-window GUI test), on Debian/Ubuntu
# as root; quiet, only what is missing, and a failure (no network, other distribution) only skips that test
XCB_PACKAGES="xvfb xauth libxkbcommon-x11-0 libxcb-cursor0 libxcb-icccm4 libxcb-image0 libxcb-keysyms1 libxcb-randr0
  libxcb-render-util0 libxcb-shape0 libxcb-xfixes0 libxcb-xkb1 libxcb-sync1 libxcb-shm0 libxcb-glx0 libx11-xcb1
  libegl1 libgl1 libfontconfig1 libdbus-1-3"
if [[ ",$extras," == *",dev,"* ]] && [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
  missing=""
  for p in $XCB_PACKAGES; do
    dpkg-query -W -f='${Status}' "$p" 2> /dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
  if [ -n "$missing" ]; then
    echo "installing system packages for the real-window GUI test:$missing"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing; } \
      > /dev/null 2>&1 || echo "setup.sh: could not install$missing (the Xvfb GUI test will skip)" >&2
  fi
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
grep -E '^torch==' packaging/constraints.txt > .venv/torch-pin.txt
PIP=(.venv/bin/python -m pip install --disable-pip-version-check -q)
"${PIP[@]}" --upgrade "pip>=24" "setuptools>=69" wheel
"${PIP[@]}" "${lock[@]}" -e ".[$extras]"
echo "evsort installed in $(pwd)/.venv (extras: $extras; constraints: ${lock[1]})"
# Compile every kernel the commands run into the user's kernel cache now, in parallel (a few minutes on
# 2 cores), so that no command pays compilation on its first run. A failure here leaves evsort usable.
if [ "$warmup" != no ]; then
  .venv/bin/evsort warmup || echo "setup.sh: evsort warmup failed; commands will compile their kernels on first use" >&2
fi
