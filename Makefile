# The two set-up commands (README): `make run` and `make test`. Both make the environment first.
.PHONY: env run test bench

env:
	@bash scripts/setup.sh

# The main job on an embedded default: a generated sample corpus through the funnel on a local Ray.
run: env
	.venv/bin/curate synth --output sample_corpus
	.venv/bin/curate run --input sample_corpus/manifest.jsonl --output runs/sample

test: env
	.venv/bin/python -m pytest -q

# Benchmarks (not part of the tests): each prints figures and ratios against a peer measured in the same run.
bench: env
	.venv/bin/pip install -q -e ".[bench]"
	.venv/bin/python bench/bench_sampling.py --meshes armadillo,icosphere,box --repeats 3 --naive-sorted
	.venv/bin/python bench/bench_shard_size.py
	.venv/bin/python bench/bench_render.py
	.venv/bin/python bench/bench_canon.py
	.venv/bin/python bench/bench_repair.py --limit 8 --peers ours512,ours1024,pymeshlab,pcu,mesh2sdf128
