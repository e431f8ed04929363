#!/usr/bin/env bash
# Re-split the device runtime (../shared/device/prepare.sh's .devcarry/a-d) into five parts that
# each fit beside the tracked tree in one device call (64 MiB in all; the tree is ~14 MiB now):
# mujoco-core and SCS's wheel (53 MiB, in pieces) go to a fifth part, e, and scikit-image to d.
# Calls 1-4 carry a, b, c and e (each `mkdir -p /root/stash && cp .devcarry/*/* /root/stash/`);
# call 5 carries d and first joins the pieces:
#     mkdir -p /root/stash && cp .devcarry/d/* /root/stash/ &&
#     cat /root/stash/scs.whl.part.* > /root/stash/$(cat .devcarry/d/SCSNAME) && rm -f /root/stash/scs.whl.part.* &&
#     bash .devcarry/d/setup-on-device.sh
# (setup-on-device.sh installs every wheel in /root/stash). Idempotent; run from the repository root.
# KERNELS=FILE: a kernel pack (an earlier GPU session's $OUT/kernels-cuda.tar.xz, or warm_kernels.py
# --pack's) goes to e as kernels-sm90.tar.xz, or to a part f of its own where e has no room for
# it; device_first_call.sh finds it in /root/stash. The script prints the carry calls to make.
set -euo pipefail
c=.devcarry
[ -d $c/a ] && [ -d $c/d ] || { echo "no $c/a-d: run ../shared/device/prepare.sh first" >&2; exit 1; }
mkdir -p $c/e
for f in $c/a/mujoco_core-*.whl; do [ -f "$f" ] && mv "$f" $c/e/; done
for f in $c/c/scikit_image-*.whl; do [ -f "$f" ] && mv "$f" $c/d/; done
# b came within 2 MiB of a call's 64 beside the tree (18 MiB, 2026-12-24): trimesh and Warp's
# Python files go with d
for f in $c/b/trimesh-*.whl $c/b/warp_py.tar.xz; do [ -f "$f" ] && mv "$f" $c/d/; done
for f in $c/d/scs-*.whl; do
  [ -f "$f" ] || continue
  basename "$f" > $c/d/SCSNAME
  rm -f $c/e/scs.whl.part.* $c/d/scs.whl.part.*
  split -b 27000000 "$f" $c/e/scs.whl.part.
  mv $c/e/scs.whl.part.ab $c/d/
  rm "$f"
done
tree=$(git ls-files -z | du -c --files0-from=- -k | tail -1 | cut -f1)
if [ -n "${KERNELS:-}" ]; then
  [ -f "$KERNELS" ] || { echo "KERNELS=$KERNELS: no such file" >&2; exit 1; }
  # into e where it fits beside the tree with 1 MiB to spare, else a part of its own, f (one
  # more carry call: any part lands in /root/stash)
  rm -f $c/*/kernels-sm90.tar.xz
  rmdir $c/f 2>/dev/null || true
  pack=$(du -k "$KERNELS" | cut -f1)
  into=e
  [ $(($(du -sk $c/e | cut -f1) + pack + tree)) -gt $((63 * 1024)) ] && into=f
  mkdir -p $c/$into
  cp "$KERNELS" $c/$into/.kernels-sm90.tar.xz.tmp
  mv $c/$into/.kernels-sm90.tar.xz.tmp $c/$into/kernels-sm90.tar.xz
  echo "kernel pack ($((pack / 1024)) MiB) in $c/$into"
fi
calls=""
for p in a b c e f; do [ -d $c/$p ] && calls="$calls $p"; done
echo "carry calls:$calls (each: mkdir -p /root/stash && cp .devcarry/*/* /root/stash/), then d"
for p in a b c d e f; do
  [ -d $c/$p ] || continue
  size=$(du -sk $c/$p | cut -f1)
  over=""
  [ $((size + tree)) -gt $((64 * 1024)) ] && over=" (too much for one call)"
  echo "$c/$p: $((size / 1024)) MiB; with the tree: $(((size + tree) / 1024)) MiB of 64$over"
done
