#!/bin/sh
# The pictures of docs/commands.md (docs/pictures/), drawn anew by this checkout's dse from small runs
# made here: two 6-generation runs on arena_gate (seeds 7 and 8) and a multi-objective one. Run it
# after a change to what a picture shows, look at each, commit them. ~1-2 min on 2 cores.
set -eu
ROOT=$(cd "$(dirname "$0")/.." && pwd)
DSE="$ROOT/.venv/bin/dse"
OUT="$ROOT/docs/pictures"
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
cd "$WORK"
for s in 7 8; do
  "$DSE" evolve --quiet --no-report --num-worlds 2 --world arena_gate --num-generations 6 --seed "$s" \
    --run-dir "runs/gate_seed$s"
done
"$DSE" evolve --quiet --no-report --num-worlds 2 --world arena_gate --fitness gate \
  --objectives distance,collision_time --num-generations 6 --seed 7 --run-dir runs/mo
"$DSE" plot-stats runs/gate_seed7 runs/gate_seed8 --dpi 80 -o "$OUT/stats.png"
"$DSE" plot-front runs/mo --dpi 70 --size 7x5 -o "$OUT/front.png"
"$DSE" plot-behaviour runs/gate_seed7 --num-bots 2 --layout shared --seed 3 --dpi 80 -o "$OUT/behaviour.png" \
  --animate "$OUT/behaviour.gif" --fps 5 --speed 4
"$DSE" plot-fsm runs/gate_seed7 --dpi 60 -o "$OUT/fsm.png"
