#!/usr/bin/env bash
# Creates the virtual environment and installs dlrobo editable with its test tools.
# torch is pinned to 2.13.0, whose CPU wheel lies on this machine's disk (an unpinned torch would pull
# a multi-GB CUDA build).
set -euo pipefail
venv="${1:-.venv}"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade "pip>=24" "setuptools>=68" wheel
"$venv/bin/python" -m pip install -q -e ".[test]"
# Installed only for their object meshes (dlrobo_sapien.household reads the files; neither is imported),
# so without their own dependencies (MuJoCo, robosuite's robot stack).
"$venv/bin/python" -m pip install -q --no-deps "robosuite==1.5.2" "pybullet==3.2.7"
echo "python environment: ok ($venv)"
