#!/usr/bin/env bash
# Build the one-folder desktop bundle of evsort (GUI + CLI) with PyInstaller.
#   bash packaging/build_bundle.sh                  # -> dist/evsort/ (run dist/evsort/evsort), warmed kernel cache
#   bash packaging/build_bundle.sh --no-warm        # skip the kernel warm-up (users compile on first use)
#   bash packaging/build_bundle.sh --out DIR        # put the bundle in DIR/evsort instead of dist/
#   bash packaging/build_bundle.sh --tar            # also pack DIR/evsort-VERSION-linux-x86_64.tar.gz
#   bash packaging/build_bundle.sh --warm-only      # only (re)do the warm-up of an existing bundle
# Needs the [bundle] extra in the venv (pip install -c packaging/constraints.txt -e '.[gui,ml,bundle]').
# Runs niced: PyInstaller's analysis and the warm-up take minutes of CPU. What and why: docs/packaging.md.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PY=${PYTHON:-$REPO/.venv/bin/python}
OUT=$REPO/dist
WARM=1
TAR=0
BUILD=1
while [ $# -gt 0 ]; do
  case "$1" in
    --no-warm) WARM=0 ;;
    --tar) TAR=1 ;;
    --warm-only) BUILD=0 ;;
    --out) OUT=$(realpath -m "$2"); shift ;;
    *) echo "build_bundle.sh: unknown argument '$1' (use: --no-warm, --tar, --out DIR)" >&2; exit 2 ;;
  esac
  shift
done
"$PY" -c "import PyInstaller" 2>/dev/null || {
  echo "build_bundle.sh: PyInstaller is not installed in $PY; install the [bundle] extra:" >&2
  echo "  $PY -m pip install -c packaging/constraints.txt -e '.[gui,ml,bundle]'" >&2
  exit 2
}
WORK=$OUT/.bundle-work
B=$OUT/evsort
INTERNAL=$B/_internal
NICE=(nice -n 10)
if [ "$BUILD" = 1 ]; then
  rm -rf "$WORK" "$B"
  mkdir -p "$WORK/src"

  # 1. evsort as pip installs it (a wheel of the tracked files: no stale build/ or egg-info leaks in)
  git ls-files --cached --others --exclude-standard -z | while IFS= read -r -d '' f; do
    [ -f "$f" ] && install -D -m 644 "$f" "$WORK/src/$f"
  done
  "${NICE[@]}" "$PY" -m pip wheel -q --no-deps --no-build-isolation -w "$WORK/wheel" "$WORK/src"
  "$PY" -m pip install -q --no-deps --no-index --target "$WORK/site" "$WORK"/wheel/evsort-*.whl

  # 2. the bundle
  EVSORT_BUNDLE_SITE=$WORK/site EVSORT_BUNDLE_WORK=$WORK "${NICE[@]}" "$PY" -m PyInstaller --noconfirm --log-level WARN \
    --distpath "$OUT" --workpath "$WORK/pyinstaller" packaging/bundle/evsort.spec

  # 3. fixed source times, then bytecode: numba's cache stamps and the .pyc files compare modification times,
  #    which must not depend on when or where the bundle is unpacked (tar keeps them)
  STAMP=$(git log -1 --format=%ct 2>/dev/null || date +%s)
  find "$INTERNAL/evsort" "$INTERNAL/evsort_bundle_cache.py" -name '*.py' -exec touch -d "@$STAMP" {} +
  "${NICE[@]}" "$PY" -m compileall -q "$INTERNAL/evsort" "$INTERNAL/evsort_bundle_cache.py"

  # 4. desktop entry and icon (install-desktop.sh writes the entry with the bundle's real path)
  cp packaging/bundle/evsort.png packaging/bundle/evsort.svg packaging/bundle/evsort.desktop "$B/"
  cat > "$B/install-desktop.sh" <<'INSTALL'
#!/usr/bin/env bash
# Add evsort to the desktop's application menu (this user): ~/.local/share/applications/evsort.desktop
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
dest=${XDG_DATA_HOME:-$HOME/.local/share}/applications
mkdir -p "$dest"
sed "s|@BUNDLE@|$here|g" "$here/evsort.desktop" > "$dest/evsort.desktop"
echo "installed $dest/evsort.desktop"
INSTALL
  chmod +x "$B/install-desktop.sh"
fi
[ -x "$B/evsort" ] || { echo "build_bundle.sh: no bundle at $B to warm up" >&2; exit 2; }

# 5. warm numba's kernel cache with the bundled program and ship it as the seed (evsort_bundle_cache.py).
#    Each line of packaging/bundle/warmup.txt is one evsort command; {bundle} and {tmp} are filled in.
if [ "$WARM" = 1 ]; then
  CACHE=$WORK/warm-cache
  TMPD=$WORK/warm-tmp
  rm -rf "$CACHE" "$TMPD"
  mkdir -p "$CACHE" "$TMPD"
  ID=$("$PY" -c "import json,sys; print(json.load(open(sys.argv[1]))['id'])" "$INTERNAL/bundle_info.json")
  grep -v -E '^\s*(#|$)' packaging/bundle/warmup.txt | while IFS= read -r line; do
    line=${line//\{bundle\}/$INTERNAL}
    line=${line//\{tmp\}/$TMPD}
    echo "warm-up: evsort $line"
    # NUMBA_CACHE_DIR too: one inherited from the caller (evsort sets it in its own process, so a build
    # started from evsort's tests or tools has it) would win over EVSORT_CACHE_DIR and the seed stay empty
    # shellcheck disable=SC2086  # the line is a command line
    EVSORT_CACHE_DIR=$CACHE NUMBA_CACHE_DIR=$CACHE/numba QT_QPA_PLATFORM=offscreen \
      NUMBA_NUM_THREADS=${NUMBA_NUM_THREADS:-1} \
      "${NICE[@]}" "$B/evsort" $line > "$TMPD/warmup.log" 2>&1 || {
      echo "build_bundle.sh: warm-up 'evsort $line' failed:" >&2; tail -20 "$TMPD/warmup.log" >&2; exit 1; }
  done
  rm -rf "$INTERNAL/numba_seed"
  cp -a "$CACHE/numba/bundle-$ID" "$INTERNAL/numba_seed"
fi

rm -rf "$WORK"
echo "bundle: $B ($(du -sh "$B" | cut -f1); run $B/evsort, add to the menu with $B/install-desktop.sh)"
if [ "$TAR" = 1 ]; then
  VERSION=$("$PY" -c "import json,sys; print(json.load(open(sys.argv[1]))['version'])" "$INTERNAL/bundle_info.json")
  tar -C "$OUT" -czf "$OUT/evsort-$VERSION-linux-$(uname -m).tar.gz" evsort
  echo "archive: $OUT/evsort-$VERSION-linux-$(uname -m).tar.gz"
fi
