#!/bin/bash
# The shipped base policy's recipe from scratch, stage by stage, timed: the clone, then
# climb-mix and climb-designs (seed 0), then climb-edge (seed 2), the commands in
# policies/base/README.md. Run it on free cores: the times are the point.
#
#   bash docs/experiments/remake_base.sh OUT      (106 min on 2 free cores)
#
# OUT/clone, OUT/designs and OUT/edge hold each step's checkpoint and log; OUT/times.txt
# the seconds each step took.
set -euo pipefail
OUT=${1:?usage: remake_base.sh OUT}
RD=${RD:-roach-design}
mkdir -p "$OUT"
step() {  # name, then the command's arguments
  local name=$1 t0 t1; shift
  t0=$(date +%s)
  "$RD" train base "$@"
  t1=$(date +%s)
  echo "$name $((t1 - t0))" | tee -a "$OUT/times.txt"
}
: > "$OUT/times.txt"
step clone --out "$OUT/clone" --stop-after imitate-scripted --seed 0
step climb-mix+climb-designs --init "$OUT/clone" --out "$OUT/designs" --init-log-std -1.6 --max-kl 0.01 \
  --seed 0 --no-select --stop-after climb-designs
step climb-edge --init "$OUT/designs" --start-at climb-edge --out "$OUT/edge" --init-log-std -1.6 \
  --max-kl 0.01 --seed 2 --no-select
awk '{s += $2} END {printf "total %d s (%.1f min)\n", s, s / 60}' "$OUT/times.txt" | tee -a "$OUT/times.txt"
