# Two entry points for a fresh machine: `make demo` and `make test`.
PY := .venv/bin/python
VENV_STAMP := .venv/.installed
# Blender's bpy needs numpy<2, so it has its own environment; hangnet runs
# its Python as a worker process (src/hangnet/sim/blender.py).
BLENDER_STAMP := .venv-blender/.installed

.PHONY: install install-blender chromium demo test bench clean

install: $(VENV_STAMP)

$(VENV_STAMP): requirements.txt requirements-dev.txt pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	$(PY) -m hangnet.sim.warmup  # the solver's kernels, compiled once (about a minute)
	touch $(VENV_STAMP)

install-blender: $(BLENDER_STAMP)

$(BLENDER_STAMP): requirements-blender.txt
	python3 -m venv .venv-blender
	.venv-blender/bin/python -m pip install --quiet -r requirements-blender.txt
	touch $(BLENDER_STAMP)

# Generate 1,024 paper-preset trials with 4 perturbed re-drops each (the
# outcome's own probability), draw them, split them, run the shipped models
# (pretrained/) on example images, fine-tune the shipped image model on the
# 656 new training trials (3 epochs, about 30 s), and print each model's
# ROC-AUC and hanged F1 on the new test split beside the physics ceiling.
# (A network trained from scratch on 656 trials answers "floor" for nearly
# every test trial: see docs/getting-started.md.)
demo: $(VENV_STAMP)
	.venv/bin/hangnet generate --preset paper --n 1024 --seed 0 --out demo/paper-1k.zarr --workers 2 --resim 4
	.venv/bin/hangnet info demo/paper-1k.zarr
	.venv/bin/hangnet show demo/paper-1k.zarr --n 16 --out demo/paper-1k.png
	.venv/bin/hangnet split demo/paper-1k.zarr --seed 0
	.venv/bin/hangnet predict pretrained/paper-classify pretrained/examples/*.png
	.venv/bin/hangnet train demo/paper-1k.zarr --task multi --recipe res --init pretrained/paper-classify --width 16 --crop 160 --downsample 2 --epochs 3 --out demo/classify
	.venv/bin/hangnet evaluate demo/paper-1k.zarr pretrained/paper-classify pretrained/paper-state demo/classify --out demo/report
	@echo "demo: wrote demo/paper-1k.zarr, demo/paper-1k.png, demo/classify and demo/report/report.md"

# The labelling page's tests drive Debian's chromium (browser downloads need
# the internet). Installed when missing and allowed (root, or sudo without a
# password); otherwise make test stops here and says how.
CHROMIUM := /usr/bin/chromium

chromium:
	@if [ ! -x $(CHROMIUM) ]; then \
	    if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	    elif sudo -n true 2>/dev/null; then sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	    else echo "make test: the browser tests need Debian's chromium: run 'sudo apt-get install chromium', then make test again" >&2; exit 1; fi; \
	fi

# The Blender engine's and the browser's tests run for real: a missing Blender
# or chromium fails them here instead of skipping.
test: $(VENV_STAMP) $(BLENDER_STAMP) chromium
	.venv/bin/ruff check src tests benchmarks examples
	.venv/bin/ruff format --check src tests benchmarks examples
	HANGNET_REQUIRE_BLENDER=1 HANGNET_REQUIRE_BROWSER=1 .venv/bin/pytest -q

bench: $(VENV_STAMP) $(BLENDER_STAMP)
	$(PY) -m pip install --quiet "warp-lang==1.19.0"  # the [warp] extra of pyproject.toml
	$(PY) benchmarks/generate_throughput.py
	$(PY) benchmarks/train_throughput.py
	$(PY) benchmarks/warp_vs_torch.py --substep
	$(PY) benchmarks/plan_decision.py
	@if [ -n "$(INFO_DATASET)" ]; then $(PY) benchmarks/info_time.py $(INFO_DATASET); \
	else echo "bench: set INFO_DATASET=a 15,000-sample dataset to time hangnet info"; fi

clean:
	rm -rf .venv .venv-blender demo .pytest_cache
