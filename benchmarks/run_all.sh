#!/usr/bin/env bash
# Runs every benchmark on one device and keeps each table in a log folder:
#   bash benchmarks/run_all.sh cuda [LOGDIR]      (or cpu)
# Each script warms up (kernel compile) before it times. Python: $PYTHON or python3.
set -uo pipefail
device=${1:-cpu}
logs=${2:-benchmark-logs}
py=${PYTHON:-python3}
mkdir -p "$logs"
cd "$(dirname "$0")/.."
run() {
  name=$1; shift
  echo "=== $name: $*"
  start=$(date +%s)
  PYTHONUNBUFFERED=1 timeout "${BENCH_TIMEOUT:-300}" "$py" "$@" 2>&1 | grep -v "CUDA warning" | tee "$logs/$name.txt"
  echo "--- $name took $(( $(date +%s) - start )) s (exit ${PIPESTATUS[0]})"
}
run risk_field benchmarks/risk_field.py --device "$device"
run warp_kernels benchmarks/warp_kernels.py --device "$device" $([ "$device" = cuda ] && echo --graph)
run rollout benchmarks/rollout.py --device "$device"
run certify benchmarks/certify.py --device "$device" --baseline-checks 12 --repeat 3
run contact benchmarks/contact.py --device "$device" $([ "$device" = cpu ] && echo --samples 20 --horizon 5 --repeat 1)
run gate benchmarks/gate.py --device "$device"
run plan benchmarks/plan.py --device "$device"
run tasks benchmarks/tasks.py --device "$device" $([ "$device" = cpu ] && echo --scene scenes/sphere_radius.usda --samples 64 --horizon 8 --runs 1 --tasks 2 --steps 60)
run fit benchmarks/fit.py --degrees 2 4 6   # CPU only (NumPy/SciPy): scan fitting per degree
