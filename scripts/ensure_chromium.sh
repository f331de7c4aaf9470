#!/usr/bin/env bash
# Make Debian's Chromium available at /usr/bin/chromium for the browser tests (tests/browser),
# which drive it with Playwright (Playwright's own browser download is not used). Installs the
# Debian package only when it is missing; refreshes the package lists only when that install
# cannot find it. Quiet on success.
set -euo pipefail
bin=/usr/bin/chromium
[ -x "$bin" ] && exit 0
export DEBIAN_FRONTEND=noninteractive
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "installing chromium (Debian package) for the browser tests" >&2
if ! $sudo apt-get install -y -qq chromium >/dev/null 2>&1; then
  $sudo apt-get update -qq >&2
  $sudo apt-get install -y -qq chromium >&2
fi
[ -x "$bin" ] || { echo "chromium did not install at $bin" >&2; exit 1; }
