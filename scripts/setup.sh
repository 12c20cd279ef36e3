#!/usr/bin/env bash
# Install everything SPF2 needs on a fresh Debian machine: the system libraries open3d loads, a
# virtual environment in .venv with the CPU build of torch, and this package with its test and nuScenes extras.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ldconfig -p | grep -q libusb-1.0; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgl1 libegl1 libgomp1 >/dev/null
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e '.[test,nuscenes]'
# the nuScenes reader's devkit (it pins numpy<2) and TrackEval (it asks for a second OpenCV): --no-deps,
# their dependencies are in pyproject.toml
.venv/bin/pip install -q --no-deps nuscenes-devkit==1.2.0 trackeval==1.3.0
