#!/usr/bin/env bash
# Print command number N (1 = main job, 2 = tests) of the README's Quickstart code block, so CI runs
# exactly what the README tells users to run.
set -euo pipefail
n=${1:?usage: ci/quickstart-command.sh N}
readme="$(dirname "$0")/../README.md"
awk '/^## Quickstart/{q=1; next} q && /^```/{if (b) exit; b=1; next} q && b && NF' "$readme" | sed -n "${n}p"
