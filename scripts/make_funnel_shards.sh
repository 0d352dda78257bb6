#!/usr/bin/env bash
# Shards for the generator's overfit check (pipelines/README.md, "Overfitting real shards"):
# `curate synth --seed 0` shapes plus a fixed list of corpus meshes from /work/shared/corpus,
# through the funnel at repair.resolution=512, with reduced sample counts (training subsamples
# 2,048 points per step anyway; 65,536 `space` samples are the volume-IoU estimate).
# Usage: scripts/make_funnel_shards.sh [OUT=runs/funnel] [CORPUS=/work/shared/corpus]  (~15 min wall, 7 CPU-min)
# Writes OUT/run (the funnel output), OUT/train and OUT/heldout (pipelines.subset).
set -euo pipefail
OUT=${1:-runs/funnel}
CORPUS=${2:-/work/shared/corpus}
mkdir -p "$OUT"
curate synth --output "$OUT/synth" --seed 0
MAN="$OUT/manifest.jsonl"
cp "$OUT/synth/manifest.jsonl" "$MAN"
for f in spot.obj duck.glb fox.glb horse_quad.obj textured_knot/texturedknot.obj featuretype.stl \
         abc_00000050.stl tray_bottom.stl fixed_top.ply three_holes.off casting_inverted.off \
         sharp_sphere.off cow.off kenney_alien.glb bunny_scan.ply armadillo.obj; do
  uid="corpus-$(basename "${f%.*}")"
  printf '{"uri": "%s", "uid": "%s", "license": null}\n' "$CORPUS/$f" "$uid" >> "$MAN"
done
curate run --input "$MAN" --output "$OUT/run" --in-process \
  --set vlm.enabled=false --set render.enabled=false --set vae.enabled=false \
  --set repair.resolution=512 --set repair.metric_points=5000 \
  --set sample.n_surface_uniform=32768 --set sample.n_surface_curvature=32768 \
  --set sample.n_near_uniform=32768 --set sample.n_near_curvature=16384 --set sample.n_space=65536
# The split: 4 corpus + 4 synth objects to overfit, the other 14 accepted objects held out.
# (synth torus and bowl have no manifest uid: their uid is the sha256 of the file.)
TORUS=493c0bdc536ee56ead325e60df9765e7ac8f1c8f3d838fc6906e56acc4b270fa
BOWL=5a14172be0db96a45a94b55a813dfb15155740d057ebdd8e9b990c64ef2807c6
python -m pipelines.subset --data "$OUT/run" --out "$OUT/train" \
  --uids corpus-spot,corpus-duck,corpus-horse_quad,corpus-fox,synth-mug,synth-chair,synth-car,synth-table
python -m pipelines.subset --data "$OUT/run" --out "$OUT/heldout" \
  --uids $TORUS,synth-capsule,synth-inverted_vase,$BOWL,corpus-texturedknot,corpus-featuretype,corpus-abc_00000050,corpus-fixed_top,corpus-three_holes,corpus-casting_inverted,corpus-sharp_sphere,corpus-cow,corpus-kenney_alien,corpus-armadillo
