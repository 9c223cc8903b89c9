#!/usr/bin/env bash
# The browser tests (tests/recon/test_viewer.py) drive Debian's chromium with its chromium-driver.
# Installs both when missing and apt is usable as root; elsewhere says so in one line and carries on
# (the browser tests then fail, naming the missing browser).
set -eu
have() { [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; }
if have; then
  exit 0
fi
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "focalstack: installing Debian's chromium and chromium-driver for the browser tests" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null 2>&1 \
         && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; } || true
  have && exit 0
fi
echo "focalstack: no /usr/bin/chromium and /usr/bin/chromedriver (install Debian's chromium and chromium-driver as root); the browser tests will fail" >&2
