# Bootstrap and everyday commands. Every target creates what it needs first,
# so on a fresh machine `make serve` and `make test` are all there is to it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
HOST   ?= 127.0.0.1
PORT   ?= 8000

.PHONY: venv serve test lint bench openapi web-vendor web-check node-tools clean

$(STAMP): pyproject.toml client/pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,scaleout]' -e ./client
	@touch $(STAMP)

venv: $(STAMP)

# The page's three.js is committed (service/web/vendor/, pinned by its package-lock.json): nothing
# to do before serving or testing. web-vendor rewrites it from npm after a version change;
# web-check (CI) fails unless it is exactly what the lock pins. Both need node + npm.
web-vendor:
	bash service/web/install.sh

web-check:
	bash service/web/install.sh --check

node-tools:
	@test -d tests/tools/node_modules/gltf-validator || (cd tests/tools && npm ci --no-audit --no-fund --silent)

serve: venv
	$(VENV)/bin/fracture serve --host $(HOST) --port $(PORT)

lint: venv
	$(VENV)/bin/ruff check fracture service client tests bench scripts docker/healthcheck.py
	$(VENV)/bin/mypy fracture service client/fracture_client scripts docker/healthcheck.py

test: venv node-tools
	$(VENV)/bin/pytest -q -p no:cacheprovider $(PYTEST_ARGS)

bench: venv
	$(PY) bench/bench_engine.py

openapi: venv
	$(PY) -m service.openapi
	$(PY) -m fracture_client._schema openapi/openapi.json

clean:
	rm -rf $(VENV) tests/tools/node_modules service/web/node_modules
