#!/usr/bin/env bash
# The checks kept out of CI's suite (pytest marker `slow`): the laid hidden-effect files without the
# floor's load, and the press-only file with dashpots below their detection limit. They lay the
# press-only and the laid designs their CI neighbours share: about 6 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pytest -q -m slow tests/ "$@"
