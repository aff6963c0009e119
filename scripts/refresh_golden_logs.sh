#!/usr/bin/env bash
# Re-record the small golden MCAP logs that CI replays with `quadlink replay --check`
# (tests/quadlink/log/test_log_replay.py::test_golden_logs_replay_check).
#
#   bash scripts/refresh_golden_logs.sh            # from the repository root
#
# Run it after an INTENDED change of the estimator, controller, mixer or motor inverse (or of the
# sensors/plant that produce the inputs), review `git diff --stat tests/data`, and commit the logs
# with the change. CI compares decoded message streams, not file hashes.
set -euo pipefail
cd "$(dirname "$0")/.."
export OPENBLAS_NUM_THREADS=1
Q=${QUADLINK:-.venv/bin/quadlink}
DIR=${GOLDEN_DIR:-tests/data}  # GOLDEN_DIR: record elsewhere (a dry run)
mkdir -p "$DIR"
record() {  # name, then quadlink sim arguments
    local name=$1; shift
    local out="$DIR/golden_${name}.mcap"
    "$Q" sim "$@" --log "$out" --json > /dev/null
    "$Q" replay "$out" --check
    echo "recorded $out ($(stat -c %s "$out") bytes)"
}
record hover_lqr_ekf --scenario hover --controller lqr --estimator ekf --duration 3 --seed 1
record hover_pd_ekf --scenario hover --controller pd --estimator ekf --duration 3 --seed 2
record faults_pid_ekf --scenario sensor-faults --controller pid --estimator ekf --duration 3 --seed 3
record poshold_lqr_mocap --scenario position-hold --controller lqr --estimator ekf --duration 3 --seed 4
