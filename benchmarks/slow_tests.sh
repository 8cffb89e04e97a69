#!/usr/bin/env bash
# The checks kept out of CI's suite (pytest marker `slow`): the paper preset's bed laid within the
# overlap bound (hours on 2 cores at the present rainfall pace, docs/compression.md), one-ball
# pebbles filling a bed and dashpots laid with a bed (about 2 and 1.5 minutes), and discovery's laid hidden-effect files and
# dashpots below their detection limit (not run while discovery's decisions are re-derived on the
# physical beds, tests/test_discovery.py DERIVED_ON_FREE_FALL_BEDS).
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pytest -q -m slow tests/ "$@"
