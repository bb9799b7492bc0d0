#!/usr/bin/env bash
# Install torchhdr into .venv and run the demo: default pipeline on a built-in synthetic scene.
# Writes torchhdr_demo/demo_stack.exr (radiance), demo_stack.png (tone-mapped), report.txt.
. "$(dirname "$0")/_env.sh"
torchhdr demo --out "${DEMO_OUT:-torchhdr_demo}" "$@"
