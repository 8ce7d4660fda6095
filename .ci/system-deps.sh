#!/usr/bin/env bash
# System libraries the Python wheels need but do not ship. open3d links libusb-1.0 at import.
set -euo pipefail
missing=()
for lib in libusb-1.0.so.0; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || missing+=("$lib")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing system package libusb-1.0-0 (needed by open3d)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
else
  echo "missing system library: ${missing[*]}; install the Debian package libusb-1.0-0 (sudo apt-get install libusb-1.0-0)" >&2
  exit 1
fi
