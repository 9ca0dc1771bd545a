#!/bin/sh
# Runs every fuzz target for SECS seconds each (default 600), one at a time,
# at low priority, on the stable toolchain (RUSTC_BOOTSTRAP lets cargo-fuzz
# pass -Zsanitizer=address), then minimises each corpus and packs the
# corpora again into corpus.tar.gz, the one committed form of the corpus
# (the test suite replays it: tests/fuzz_corpus.rs). The unpacked corpus/
# is a work directory, unpacked from the archive when missing.
#   fuzz/run.sh [SECS] [TARGET...]
# Builds in fuzz/target unless CARGO_TARGET_DIR says otherwise.
set -eu
cd "$(dirname "$0")"
secs=${1:-600}
[ $# -gt 0 ] && shift
targets=${*:-"stack_file scenario filter_step"}
export RUSTC_BOOTSTRAP=1
[ -d corpus ] || tar -xzf corpus.tar.gz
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
# Reproducible archive: sorted names, no times or owners.
tar --sort=name --mtime=@0 --owner=0 --group=0 --numeric-owner -cf - corpus | gzip -9n >corpus.tar.gz
echo "corpus.tar.gz: $(tar -tzf corpus.tar.gz | grep -vc '/$') files"
