#!/bin/sh
# Runs every `cargo fuzz` target in turn for SECONDS (60 by default) on its
# corpus (fuzz/seed.sh builds them) and prints one line per target: its
# executions, and whether it crashed (the input is then in
# fuzz/artifacts/<target>/). Logs go to fuzz/logs/<target>.log (untracked).
#
#   fuzz/run-all.sh [SECONDS]
#   NO_BUILD=1 fuzz/run-all.sh 60     # run the targets as last built, without cargo
set -u
cd "$(dirname "$0")"
secs=${1:-60}
mkdir -p logs
status=0
for t in $(cargo +nightly fuzz list); do
    log=logs/$t.log
    if [ -n "${NO_BUILD:-}" ]; then
        mkdir -p "corpus/$t" "artifacts/$t"
        "target/x86_64-unknown-linux-gnu/release/$t" -artifact_prefix="artifacts/$t/" \
            -max_total_time="$secs" -malloc_limit_mb=1024 -print_final_stats=1 \
            "corpus/$t" >"$log" 2>&1
    else
        cargo +nightly fuzz run "$t" -- -max_total_time="$secs" -malloc_limit_mb=1024 \
            -print_final_stats=1 >"$log" 2>&1
    fi
    rc=$?
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1)
    if [ "$rc" -eq 0 ]; then
        printf '%-22s %10s executions in %s s, %s, no crash\n' "$t" "${execs:-?}" "$secs" "$cov"
    else
        status=1
        printf '%-22s %10s executions, CRASH (exit %s): see %s\n' "$t" "${execs:-?}" "$rc" "$log"
    fi
done
exit $status
