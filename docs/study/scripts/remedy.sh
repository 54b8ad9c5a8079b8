#!/usr/bin/env bash
# The remedy against the weakest factors (docs/study/12-breaking-points.md): the shipped recipe on
# demonstrations whose stand starts anywhere within SPREAD m (default 0.04) and whose object is
# nudged up to NUDGE mm (default 30; 0 for none) during the approach, the operator re-grasping it.
# SPREAD=0.04 NUDGE=0 is the stand spread alone, SPREAD=0 NUDGE=30 the nudge alone. Three stages,
# each resumable (run the script again with the same OUT_DIR and settings):
#
#   docs/study/scripts/remedy.sh OUT_DIR
#
# 1. `reproduce`: 50 such demonstrations, Bi-ACT and w/o force (seed 0), the nine-object table at
#    evaluation seed set 0 (the table the aim says must be no worse than the shipped pair's);
# 2. the pair's breaking points on the shipped pair's weakest factors (its sweeps' trials, seed set 2),
#    gathered into OUT_DIR/breaking/breaking_remedy.json;
# 3. the aim's two points, nudge = 30 mm and 2 distractors, on the same trials.
#
# VARIANTS="bi_act" runs one variant (default "bi_act no_force"); run again with both to add the other.
set -euo pipefail
out=$(realpath -m "${1:?usage: $0 OUT_DIR}")
biact=${BIACT_DRAKE:-biact-drake}
here=$(cd "$(dirname "$0")" && pwd)
objects=foam_ball,softball,canele,glue_jar,eye_cream_jar
variants=${VARIANTS:-bi_act no_force}
spread=${SPREAD:-0.04}
nudge=${NUDGE:-30}
# What the demonstrations vary, for the labels and notes.
what=()
nonzero() { awk "BEGIN{exit !($1 > 0)}"; }
nonzero "$spread" && what+=("stand spread $(awk "BEGIN{print $spread*100}") cm")
nonzero "$nudge" && what+=("nudges to $nudge mm")
[ ${#what[@]} -gt 0 ] || { echo "SPREAD and NUDGE are both 0: that is the shipped recipe" >&2; exit 2; }
what=$(IFS=,; echo "${what[*]}" | sed 's/,/, /g')
mkdir -p "$out"
printf 'base: cpu\naugment_force_noise: 0.5\naugment_color: 0.3\n' > "$out/colour.yaml"

echo "== reproduce"
"$biact" reproduce --out "$out/repro" --task pick_place --grasp-opening full --object-colors random \
    --stand-spread "$spread" --nudge "$nudge" --config "$out/colour.yaml" --seeds 0 --variants "${variants// /,}" \
    --mode ensemble --workers 2 \
    > "$out/reproduce.log" 2>&1
declare -A policies
for variant in $variants; do
    policies[$variant]=$out/remedy_$variant.pt
    [ -f "${policies[$variant]}" ] || "$biact" export-policy "$out/repro/runs/pick_place_${variant}_s0/best.pt" \
        "${policies[$variant]}" --mode ensemble --note "the remedy (docs/study/12): $what"
done

echo "== breaking points"
BI_ACT=${policies[bi_act]:-} NO_FORCE=${policies[no_force]:-} BI_ACT_LABEL="Bi-ACT, remedy" \
    NO_FORCE_LABEL="w/o force, remedy" VARIANTS=$variants ONLY=object_x,object_y,nudge NAME=breaking_remedy.json \
    NOTE="the remedy's pair ($what), ensembled, foam ball, softball, canelé, glue jar and eye-cream jar × 5 trials per value, evaluation seed set 2" \
    BIACT_DRAKE=$biact bash "$here/breaking_points.sh" "$out/breaking"

echo "== the aim's points"
for variant in $variants; do
    mkdir -p "$out/aim/$variant"
    for point in nudge=30 distractors=2; do
        "$biact" sweep --policy "${policies[$variant]}" --task pick_place --objects "$objects" --trials 5 --seed 2 \
            --mode ensemble --workers 2 --vary "$point" --out "$out/aim/$variant/${point%%=*}" --resume --json \
            > "$out/aim/$variant.${point%%=*}.json.log" 2> "$out/aim/$variant.${point%%=*}.log"
    done
done
echo "done: $out/repro (the table), $out/breaking/breaking_remedy.json, $out/aim/*/*/sweep.json"
