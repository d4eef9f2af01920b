# Two entry points for a fresh machine: `make demo` and `make test`.
PY := .venv/bin/python
VENV_STAMP := .venv/.installed

.PHONY: install demo test bench clean

install: $(VENV_STAMP)

$(VENV_STAMP): requirements.txt requirements-dev.txt pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(VENV_STAMP)

# Generate a small dataset with the paper preset and draw a picture of it.
demo: $(VENV_STAMP)
	.venv/bin/hangnet generate --preset paper --n 256 --seed 0 --out demo/paper-256.zarr --workers 2 --batch 128 --compile
	.venv/bin/hangnet info demo/paper-256.zarr
	.venv/bin/hangnet show demo/paper-256.zarr --n 16 --out demo/paper-256.png
	@echo "demo: wrote demo/paper-256.zarr and demo/paper-256.png"

test: $(VENV_STAMP)
	.venv/bin/ruff check src tests benchmarks
	.venv/bin/ruff format --check src tests benchmarks
	.venv/bin/pytest -q

bench: $(VENV_STAMP)
	$(PY) benchmarks/generate_throughput.py

clean:
	rm -rf .venv demo .pytest_cache
