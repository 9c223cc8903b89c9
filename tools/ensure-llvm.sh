#!/usr/bin/env bash
# Make sure Dr.Jit's LLVM backend finds a working libLLVM (>= 16; LLVM 15 crashes).
# Installs Debian's libllvm19 when none is found and apt is usable, else explains and fails.
set -eu
py=${1:-.venv/bin/python}
check() { "$py" -c "import sys, focalstack.render.llvm as l; sys.exit(l.main())"; }
if check >/dev/null 2>&1; then
  exit 0
fi
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "focalstack: installing Debian's libllvm19 for Dr.Jit" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q libllvm19 >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q libllvm19 >/dev/null; }
  check >/dev/null && exit 0
fi
check   # prints the library, or what to install
