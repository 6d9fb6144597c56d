#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the demo: synthesise a short 4-camera sequence from the packaged walk clip,
# track it with PF-PSO on the best OpenCL device, print frames/s and the error in mm.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh bench
exec .venv/bin/clpfpso demo "$@"
