# Two commands on a fresh machine: `make demo` and `make test`.
# Both set up what they need (idempotent): Debian packages open3d needs, a
# virtual environment, the local CPU torch wheel, then the package itself.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DEBS    := libusb-1.0-0 libgl1 libegl1
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
OUT     ?= bench.json

.PHONY: setup demo test test-all lint bench bench-quick bench-json clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get update -qq && $(SUDO) DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi
	[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/manipgraph demo

test: setup
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/python -m pytest -q -m ''

lint: setup
	$(BIN)/ruff check .

bench-quick: setup
	$(BIN)/python -m benchmarks --quick

bench: setup
	$(BIN)/python -m benchmarks

bench-json: setup
	$(BIN)/python -m benchmarks --json $(OUT)

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
