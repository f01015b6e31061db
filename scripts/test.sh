#!/usr/bin/env bash
# Run jamrl's test suite (after scripts/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} RAY_AUTH_MODE=disabled
exec .venv/bin/python -m pytest "$@"
