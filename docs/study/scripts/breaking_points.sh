#!/usr/bin/env bash
# The shipped pair's breaking points (docs/study/12-breaking-points.md): every sweep factor from its
# mildest value out, until total success (pick-and-place: the place stage) falls below 90 %; the
# two trained objects and the three hardest unseen ones, 5 trials each per value, ensembled,
# evaluation seed set 2 (the study's shifts set; seed set 0 stays the tables').
#
#   docs/study/scripts/breaking_points.sh OUT_DIR
#
# Resumable: run it again and every sweep keeps its finished trials (--resume). After each factor,
# both variants' finished sweeps are gathered into OUT_DIR/breaking_shipped_pair.json (the
# `breaking` table kind's file; `python -m biact_drake.evaluation.study --plot-shifts` draws it).
# On another machine, with OUT_DIR gone:
#
#   KEEP=docs/study/data/breaking_shipped_pair.json docs/study/scripts/breaking_points.sh OUT_DIR
#
# keeps that file's factors and baselines (reruns neither) and gathers
# the rest after them.
#
# Another pair (a remedy's): BI_ACT=FILE.pt NO_FORCE=FILE.pt, the variants' labels in the files
# (BI_ACT_LABEL, default "Bi-ACT"; NO_FORCE_LABEL, default "w/o force"), the gathered file's NAME
# (default breaking_shipped_pair.json) and NOTE, ONLY=name,name... to run some of the sweeps below, and
# VARIANTS="bi_act" to run one variant (default "bi_act no_force").
set -euo pipefail
out=$(realpath -m "${1:?usage: $0 OUT_DIR}")
biact=${BIACT_DRAKE:-biact-drake}
# The Python beside the biact-drake command (its virtual environment's), unless PYTHON says.
python=${PYTHON:-$(dirname "$(command -v "$biact")")/python}
models=$(cd "$(dirname "$0")/../../.." && pwd)/models/policies
objects=foam_ball,softball,canele,glue_jar,eye_cream_jar
declare -A policies=([bi_act]=${BI_ACT:-$models/pick_place_bi_act.pt} [no_force]=${NO_FORCE:-$models/pick_place_no_force.pt})
variants=${VARIANTS:-bi_act no_force}
name_out=${NAME:-breaking_shipped_pair.json}
note=${NOTE:-the shipped pair, ensembled, foam ball, softball, canelé, glue jar and eye-cream jar × 5 trials per value, evaluation seed set 2}
declare -A labels=([bi_act]=${BI_ACT_LABEL:-Bi-ACT} [no_force]=${NO_FORCE_LABEL:-w/o force})
# NAME:FACTOR=VALUES, the values from the mildest out (the cheap, early-breaking ones first).
sweeps=(
    object_x:object_x=0.005,0.01,0.02,0.04
    object_y:object_y=0.005,0.01,0.02,0.04
    nudge:nudge=5,10,20,30
    camera_x:camera_x=0.01,0.02,0.04,0.08
    camera_y:camera_y=0.01,0.02,0.04,0.08
    camera_z:camera_z=0.01,0.02,0.04,0.08
    torque_noise:torque_noise=0.01,0.03,0.1,0.3
    mass:mass=1.5,2,3,5
    light_down:light=0.5,0.25,0.1,0.05
    light_up:light=2,3,5,8
    light_azimuth:light_azimuth=45,90,135,180
    delay:delay=100,200,400,800
    distractors:distractors=1,2,4,5
)
keep=${KEEP:+$(realpath "$KEEP")}
# A factor the kept file holds for both variants (none without KEEP).
kept() { [ -n "$keep" ] && "$python" -c '
import json, sys
record = json.load(open(sys.argv[1]))
sys.exit(not all(sys.argv[2] in [s["sweep"] for s in v["sweeps"]] for v in record["variants"].values()))
' "$keep" "$1"; }
# The same trials unshifted first: each variant's baseline on this seed set.
for variant in $variants; do
    [ -n "$keep" ] && break
    echo "== $variant baseline"
    mkdir -p "$out/$variant"
    "$biact" eval --policy "${policies[$variant]}" --task pick_place --objects "$objects" --trials 5 --seed 2 \
        --mode ensemble --workers 2 --out "$out/$variant/baseline" --resume --json \
        --label "${labels[$variant]}, unshifted" > "$out/$variant/baseline.json.log" 2> "$out/$variant/baseline.log"
done
done_sweeps=()
for entry in "${sweeps[@]}"; do
    name=${entry%%:*}
    vary=${entry#*:}
    if [ -n "${ONLY:-}" ] && [[ ",$ONLY," != *",$name,"* ]]; then
        continue
    fi
    if kept "$name"; then
        echo "== $name: kept from $keep"
        continue
    fi
    for variant in $variants; do
        echo "== $variant $name ($vary)"
        mkdir -p "$out/$variant"
        "$biact" sweep --policy "${policies[$variant]}" --task pick_place --objects "$objects" --trials 5 \
            --seed 2 --mode ensemble --workers 2 --vary "$vary" --until-below 0.9 \
            --out "$out/$variant/$name" --resume --json > "$out/$variant/$name.json.log" \
            2> "$out/$variant/$name.log"
    done
    done_sweeps+=("$name")
    args=()
    for variant in $variants; do
        [ -n "$keep" ] || args+=(--baseline "${labels[$variant]}=$out/$variant/baseline/results.json")
    done
    for variant in $variants; do
        dirs=$(printf '%s,' "${done_sweeps[@]/#/$out/$variant/}")
        args+=("${labels[$variant]}=${dirs%,}")
    done
    "$python" -m biact_drake.evaluation.study --breaking "$out/$name_out" "$note" ${keep:+--keep "$keep"} "${args[@]}"
done
