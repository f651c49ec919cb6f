# Bootstrap and everyday commands. Every target creates what it needs first,
# so on a fresh machine `make serve` and `make test` are all there is to it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
HOST   ?= 127.0.0.1
PORT   ?= 8000

.PHONY: venv serve test lint bench openapi web-vendor node-tools clean

$(STAMP): pyproject.toml client/pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,scaleout]' -e ./client
	@touch $(STAMP)

venv: $(STAMP)

web-vendor:
	@if [ -f service/web/install.sh ]; then bash service/web/install.sh; fi

node-tools:
	@test -d tests/tools/node_modules/gltf-validator || (cd tests/tools && npm ci --no-audit --no-fund --silent)

serve: venv web-vendor
	$(VENV)/bin/fracture serve --host $(HOST) --port $(PORT)

lint: venv
	$(VENV)/bin/ruff check fracture service client tests bench scripts docker/healthcheck.py
	$(VENV)/bin/mypy fracture service client/fracture_client scripts docker/healthcheck.py

test: venv web-vendor node-tools
	$(VENV)/bin/pytest -q -p no:cacheprovider $(PYTEST_ARGS)

bench: venv
	$(PY) bench/bench_engine.py

openapi: venv
	$(PY) -m service.openapi

clean:
	rm -rf $(VENV) tests/tools/node_modules service/web/node_modules service/web/vendor
