#!/usr/bin/env bash
# Installs the Debian 12 packages spotter needs, only those that are missing (run as root).
#   scripts/install-deps.sh           what the build, the demo and the benchmarks need
#   scripts/install-deps.sh --tests   and what only the tests need (Chromium, for the report's browser test; ccache,
#                                     which keeps the test builds' objects between runs)
set -euo pipefail
packages=(build-essential cmake pkg-config libasio-dev libeigen3-dev libfmt-dev catch2 libbenchmark-dev libstb-dev
  libmujoco-dev libosmesa6-dev libqhull-dev libcurl4-openssl-dev libsimdjson-dev libtomlplusplus-dev libcli11-dev
  libzip-dev libmsgpack-cxx-dev libssl-dev libavcodec-dev libavformat-dev libzmq3-dev cppzmq-dev
  python3 python3-numpy python3-msgpack python3-websockets
  slurm-wlm munge)
[[ "${1:-}" == "--tests" ]] && packages+=(chromium ccache)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "spotter: installing ${missing[*]}"
  SUDO=""
  [[ $(id -u) -eq 0 ]] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
