#!/usr/bin/env bash
# Installs the system libraries the Python packages need at import time, only where they are missing.
# Today: libusb-1.0 for open3d. Idempotent and quiet when nothing is to do.
set -euo pipefail

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }

if ! have_lib 'libusb-1.0.so.0'; then
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "ensure_system_libs: libusb-1.0 is missing and apt-get is not available; install libusb-1.0 for open3d" >&2
        exit 1
    fi
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "ensure_system_libs: installing libusb-1.0-0 (needed by open3d)"
    $SUDO apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
