#!/bin/sh
# The soak: one demo run with ten SIGKILLs of each service (filter,
# dynamics, sensor, operator) in flight, each restart ready before the next
# kill. Prints the figures and writes them to tests/soak/last-run.json (run
# output, gitignored; override with SEPF_SOAK_OUT). Several minutes; not
# part of CI (the CI suite kills each service once: tests/faults.rs).
set -eu
cd "$(dirname "$0")/../.."
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target}
export SEPF_SOAK_OUT=${SEPF_SOAK_OUT:-$PWD/tests/soak/last-run.json}
nice cargo test -p sepf-system-tests --test faults -- --ignored --exact \
    soak_ten_sigkills_of_each_service --nocapture
echo "figures: $SEPF_SOAK_OUT"
