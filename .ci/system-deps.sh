#!/usr/bin/env bash
# Install the system libraries cyipopt builds against (IPOPT with MUMPS), only when missing.
set -euo pipefail
if pkg-config --exists ipopt 2>/dev/null; then
  exit 0
fi
if [ "$(id -u)" != "0" ]; then
  SUDO=sudo
else
  SUDO=
fi
echo "installing IPOPT system libraries (coinor-libipopt-dev)…"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
  coinor-libipopt-dev liblapack-dev libblas-dev pkg-config >/dev/null
