#!/usr/bin/env bash
# Fuzz every cargo-fuzz target in fuzz/, one after the other (README
# "Fuzzing"), and print a summary table.
#
#   scripts/fuzz.sh [BUDGET] [TARGET...]
#
# BUDGET per target: `<N>s` fuzzes N seconds, `<N>` N executions (stopping at
# 10 minutes all the same); the default is 1000000 executions or 10 minutes,
# whichever comes first. TARGETs default to all of them.
#
# Each run starts from the committed seeds (fuzz/corpus/<target>/, never
# written to) and grows its own corpus in $FUZZ_WORK/corpus/<target>/;
# crashes, timeouts and out-of-memory inputs land in
# $FUZZ_WORK/artifacts/<target>/. A finding goes to fuzz/regressions/<target>/
# once fixed (the replay test `cargo test -p wysiwyd-server --test
# fuzz_replay` runs those on stable). Limits: 512 MB RSS, 10 s per input,
# one job and one worker (the machine is shared), niced.
#
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`);
# without them it says so and exits 0. Environment: FUZZ_TARGET_DIR (build
# folder, default fuzz/target), FUZZ_WORK (default fuzz/work),
# FUZZ_SANITIZER (default none: every crate here forbids unsafe code, so the
# fuzzer hunts panics, overflows, hangs and memory blow-ups; `address` adds
# ASan for the dependencies' unsafe code at about half the speed).
set -euo pipefail
cd "$(dirname "$0")/.."

budget="${1:-1000000}"
shift || true
all_targets=(proto_request json_request rle polygon bitmap kitti_calib kitti_label kitti_points coco_json)
targets=("${@:-${all_targets[@]}}")
target_dir="${FUZZ_TARGET_DIR:-$PWD/fuzz/target}"
work="${FUZZ_WORK:-$PWD/fuzz/work}"
sanitizer="${FUZZ_SANITIZER:-none}"
max_time=600

if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz.sh: skipped: no nightly toolchain (rustup toolchain install nightly)"
    exit 0
fi
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: skipped: cargo-fuzz is not installed (cargo install cargo-fuzz)"
    exit 0
fi

case "$budget" in
    *s) limit=(-max_total_time="${budget%s}") ;;
    *) limit=(-runs="$budget" -max_total_time="$max_time") ;;
esac

nice -n 10 cargo +nightly fuzz build -s "$sanitizer" -a --target-dir "$target_dir" 2>&1 | tail -n 1
summary="$work/summary.md"
mkdir -p "$work"
{
    echo "| target | executions | exec/s | fuzzing s | peak RSS MB | crashes | timeouts | out of memory |"
    echo "|---|---:|---:|---:|---:|---:|---:|---:|"
} >"$summary"
failed=0
for t in "${targets[@]}"; do
    mkdir -p "$work/corpus/$t" "$work/artifacts/$t" "$work/logs"
    log="$work/logs/$t.log"
    echo "== $t (${budget})"
    start=$(date +%s)
    # `cargo fuzz run` rebuilds first when the sources moved: build now, so
    # that the time below is fuzzing time alone.
    nice -n 10 cargo +nightly fuzz build -s "$sanitizer" -a --target-dir "$target_dir" "$t" >/dev/null 2>&1
    # libFuzzer with -jobs writes the run's output to fuzz-<job>.log in the
    # working folder: run there and keep it as the target's log.
    (
        cd "$work/logs"
        rm -f fuzz-0.log
        nice -n 10 cargo +nightly fuzz run -s "$sanitizer" -a --target-dir "$target_dir" \
            --fuzz-dir "$OLDPWD/fuzz" "$t" "$work/corpus/$t" "$OLDPWD/fuzz/corpus/$t" -- \
            -rss_limit_mb=512 -timeout=10 -jobs=1 -workers=1 -print_final_stats=1 \
            -artifact_prefix="$work/artifacts/$t/" "${limit[@]}" >/dev/null 2>&1 || true
        mv -f fuzz-0.log "$log" 2>/dev/null || true
    )
    wall=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$log" 2>/dev/null | grep -o 'in [0-9]*' | grep -o '[0-9]*' || echo "?")
    stat() { grep -o "stat::$1: *[0-9]*" "$log" 2>/dev/null | tail -n 1 | grep -o '[0-9]*$' || echo "?"; }
    count() { find "$work/artifacts/$t" -name "$1-*" -newermt "@$start" | wc -l; }
    crashes=$(count crash)
    timeouts=$(count timeout)
    ooms=$(count oom)
    [[ $crashes$timeouts$ooms == 000 ]] || failed=1
    echo "| $t | $(stat number_of_executed_units) | $(stat average_exec_per_sec) | $wall | $(stat peak_rss_mb) | $crashes | $timeouts | $ooms |" |
        tee -a "$summary"
done
echo
cat "$summary"
echo "(logs: $work/logs/; findings: $work/artifacts/)"
exit "$failed"
