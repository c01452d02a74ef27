#!/usr/bin/env bash
# Fresh-clone proof of the suite: RUNS consecutive `.ci/run` on new clones of this repository's
# HEAD, then HOG_RUNS more with a CPU hog (`python3 -c 'while True: pass'`) beside them. No
# reruns anywhere: one failure is a failure. Prints one line per run (start, end, seconds, exit
# status, pytest's summary line) and leaves each run's log in $OUT.
#
#   bash bench/ci_proof.sh                 # 3 quiet + 2 with the hog
#   RUNS=1 HOG_RUNS=0 bash bench/ci_proof.sh
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
RUNS=${RUNS:-3}
HOG_RUNS=${HOG_RUNS:-2}
OUT=${OUT:-/tmp/rci_ci_proof}
REPO=$(pwd)
HEAD=$(git rev-parse --short HEAD)
mkdir -p "$OUT"
failed=0

one() {  # one() NAME HOG
    local name=$1 hog=$2 dir="$OUT/clone-$1" hog_pid=""
    rm -rf "$dir"
    git clone -q "$REPO" "$dir"
    if [ "$hog" = 1 ]; then
        python3 -c 'while True: pass' &
        hog_pid=$!
    fi
    local t0 start
    t0=$(date +%s)
    start=$(date -u +%FT%TZ)
    (cd "$dir" && CI=true bash .ci/run) > "$OUT/$name.log" 2>&1 < /dev/null
    local rc=$?
    [ -n "$hog_pid" ] && kill "$hog_pid" 2>/dev/null
    local summary
    summary=$(grep -E '^[0-9]+ (passed|failed)|passed|failed' "$OUT/$name.log" | tail -1)
    printf '%s  %s -> %s  %5ss  hog=%s  exit %s  %s\n' "$name" "$start" "$(date -u +%FT%TZ)" \
        "$(( $(date +%s) - t0 ))" "$hog" "$rc" "$summary"
    [ $rc -eq 0 ] || failed=1
    rm -rf "$dir"
}

echo "fresh-clone .ci/run of $HEAD on $(hostname), $(nproc) cores; logs in $OUT"
for i in $(seq 1 "$RUNS"); do one "quiet-$i" 0; done
for i in $(seq 1 "$HOG_RUNS"); do one "hog-$i" 1; done
exit $failed
