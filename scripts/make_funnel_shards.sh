#!/usr/bin/env bash
# Shards for the generator's overfit check (pipelines/README.md, "Overfitting real shards"):
# `curate synth --seed 0` shapes plus a fixed list of corpus meshes from /work/shared/corpus,
# through the funnel at repair.resolution=512, with reduced sample counts (training subsamples
# 2,048 points per step anyway; 65,536 `space` samples are the volume-IoU estimate).
# Usage: scripts/make_funnel_shards.sh [OUT=runs/funnel] [CORPUS=/work/shared/corpus]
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
