#!/usr/bin/env bash
# The first device call after the runtime's carry calls (benchmarks/devcarry_repack.sh; calls 1-4
# carry .devcarry/a, b, c and e with `mkdir -p /root/stash && cp .devcarry/*/* /root/stash/`).
# This call carries .devcarry/d, holding COMMIT (`git rev-parse HEAD` of a clean tree here):
#
#     END=575 bash benchmarks/device_first_call.sh
#
# It joins SCS's wheel, installs the runtime into /tmp/site, copies the tree (the committed
# snapshot) to /tmp/repo and runs Issue 14's grid for the card it finds: GRIDS as
# gpu_session.sh's, default 17 Newton shards of Table V on an H200 (143 GB), 11 on an H100 (80 GB:
# 17 shards took 94 GB). END: seconds from this script's start by which the shards stop.
# Later calls on the warm machine:
#     cd /tmp/repo && export PYTHONPATH=/tmp/site:/tmp/repo RISKMPPI_COMMIT=$(cat COMMIT) &&
#     MPS=1 GRIDS=... END=575 bash benchmarks/gpu_session.sh table2
set -uo pipefail
[ -f .devcarry/d/setup-on-device.sh ] && [ -f .devcarry/d/COMMIT ] || {
  echo "carry .devcarry/d with setup-on-device.sh and COMMIT" >&2
  exit 2
}
mkdir -p /root/stash && cp .devcarry/d/* /root/stash/
if [ -f .devcarry/d/SCSNAME ]; then
  cat /root/stash/scs.whl.part.* >"/root/stash/$(cat .devcarry/d/SCSNAME)" && rm -f /root/stash/scs.whl.part.*
fi
bash .devcarry/d/setup-on-device.sh >/tmp/setup.log 2>&1 || { tail -20 /tmp/setup.log; exit 1; }
echo "runtime installed after $SECONDS s"
mkdir -p /tmp/repo && tar cf - --exclude=./.devcarry --exclude=./.git . | tar xf - -C /tmp/repo
cp .devcarry/d/COMMIT /tmp/repo/COMMIT
cd /tmp/repo || exit 1
export PYTHONPATH=/tmp/site:/tmp/repo RISKMPPI_COMMIT
RISKMPPI_COMMIT=$(cat COMMIT)
card=$(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | head -1)
echo "card: $card; commit $RISKMPPI_COMMIT"
if [ -z "${GRIDS:-}" ]; then
  case $card in
  *H200*) GRIDS="table5:17:--dynamics newton" ;;
  *) GRIDS="table5:11:--dynamics newton" ;;
  esac
fi
export GRIDS
# .devcarry/d/kernels-sm90.tar.xz, where the carry has it: the CUDA modules compiled here on the CPU
# (`python benchmarks/warm_kernels.py scenes/franka_hearts.usda --dynamics newton --device cpu
# --pack .devcarry/d/kernels-sm90.tar.xz`), unpacked before the warm-up in place of compiling them.
# Better: the kernels-cuda.tar.xz an earlier GPU session's first call returned (gpu_session.sh packs
# the machine's cache after its first shards), placed by `KERNELS=FILE bash benchmarks/devcarry_repack.sh`
# (into .devcarry/e, or a part f of its own; it prints the carry calls; any part lands in /root/stash): it also
# holds the Newton modules that differ on CUDA, which a CPU-built pack cannot (same commit's
# kernels/ and the same Newton and Warp: a module whose code changed has another hash, compiles)
[ -f /root/stash/kernels-sm90.tar.xz ] && export KERNELS=/root/stash/kernels-sm90.tar.xz
END=$((${END:-575} - SECONDS)) MPS=${MPS:-1} bash benchmarks/gpu_session.sh table2
