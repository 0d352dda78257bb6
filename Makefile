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

bench: env
	.venv/bin/python bench/bench_sampling.py
	.venv/bin/python bench/bench_repair.py --limit 8
