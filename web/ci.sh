#!/usr/bin/env bash
# The web package's CI: install (npm ci, from package-lock.json), build web/dist, run the Node tests,
# then the browser test in Debian's chromium (skipped, saying why, where chromium is absent).
#
#   bash web/ci.sh            everything
#   bash web/ci.sh --build    install and build only (what `vhma view` needs)
#
# The browser test plays horse-gallop encoded at 0.05% of the diagonal: when the corpus
# (../shared/corpus beside the repository) and a Python with vhma are present, the file is encoded
# once and kept in $VHMA_WEB_CACHE (default ~/.cache/vhma-web); set VHMA_WEB_FILE to use another file.
# Needs: node >= 18 and npm; for the browser test, `apt-get install -y chromium`.
set -euo pipefail
cd "$(dirname "$0")"
npm ci --no-audit --no-fund --loglevel=error
npm run build
if [ "${1:-}" = "--build" ]; then exit 0; fi
node --test test/*.test.js

repo="$(cd .. && pwd)"
py="${VHMA_PYTHON:-$repo/.venv/bin/python}"
[ -x "$py" ] || py=python3
export VHMA_PYTHON="$py"
corpus="$repo/../shared/corpus/horse-gallop/his_horse-gallop.tar.xz"
if [ -z "${VHMA_WEB_FILE:-}" ] && [ -f "$corpus" ] && "$py" -c "import vhma" 2>/dev/null; then
  cache="${VHMA_WEB_CACHE:-${HOME:-/tmp}/.cache/vhma-web}"
  mkdir -p "$cache"
  file="$cache/horse-gallop-0.05.vhma"
  if [ ! -s "$file" ]; then
    echo "web/ci.sh: encoding horse-gallop at 0.05% for the browser test (once; minutes)"
    nice -n 10 "$py" -m vhma.cli encode "$corpus" -o "$file" --max-error 0.05% > /dev/null
  fi
  export VHMA_WEB_FILE="$file"
fi
node --test browser-test/*.test.js
