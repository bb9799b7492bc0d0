#!/usr/bin/env bash
# Install torchhdr with its test extra into .venv and run the test suite. Extra args go to pytest.
. "$(dirname "$0")/_env.sh" test
python -m pytest "$@"
