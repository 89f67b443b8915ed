#!/bin/sh
# Headless Chromium and its driver from Debian's packages, for tests/console/test_console_browser.py.
# Installs `chromium chromium-driver` when either is missing and this runs as root; otherwise says why not.
# Exits 0 either way: the browser test skips with the reason written to test-output/chromium-missing.txt.
set -u
reason_file="test-output/chromium-missing.txt"
mkdir -p test-output
have() { [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; }
if have; then
    rm -f "$reason_file"
    exit 0
fi
if [ "$(id -u)" != "0" ]; then
    reason="chromium or chromedriver missing and not root: run 'apt-get install chromium chromium-driver' as root"
elif ! command -v apt-get >/dev/null 2>&1; then
    reason="chromium or chromedriver missing and no apt-get on this machine (Debian packages chromium, chromium-driver)"
else
    echo "ensure_chromium: installing chromium chromium-driver (Debian packages) for the console's browser test"
    if DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 \
        || { apt-get update -q >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; }; then
        have && { rm -f "$reason_file"; exit 0; }
    fi
    reason="apt-get install chromium chromium-driver failed (no package source reachable?)"
fi
echo "ensure_chromium: $reason" >&2
echo "$reason" > "$reason_file"
exit 0
