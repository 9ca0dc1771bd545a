#!/bin/sh
# Runs every fuzz target for SECS seconds each (default 600), one at a time,
# at low priority, on the stable toolchain (RUSTC_BOOTSTRAP lets cargo-fuzz
# pass -Zsanitizer=address), then minimises each corpus in place.
#   fuzz/run.sh [SECS] [TARGET...]
set -eu
cd "$(dirname "$0")"
secs=${1:-600}
[ $# -gt 0 ] && shift
targets=${*:-"stack_file scenario filter_step"}
export RUSTC_BOOTSTRAP=1
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/work/targets/rel-fuzz}
for t in $targets; do
    mkdir -p corpus/$t logs
    echo "== $t: ${secs}s"
    nice cargo fuzz run -O "$t" "corpus/$t" -- \
        -max_total_time="$secs" -max_len=8192 -timeout=10 -rss_limit_mb=2048 \
        -print_final_stats=1 >"logs/$t.log" 2>&1 || { echo "$t: FAILED (see logs/$t.log)"; continue; }
    tail -n 12 "logs/$t.log"
    nice cargo fuzz cmin -O "$t" "corpus/$t" >"logs/$t.cmin.log" 2>&1 || echo "$t: cmin failed"
    echo "$t: $(ls corpus/$t | wc -l) corpus files after cmin"
done
