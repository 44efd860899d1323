# The two commands a newcomer needs: `make demo` and `make test`.
# Both create .venv with Python 3.11 (or $(PYTHON)) and install the project into it.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint typecheck check bench venv clean install

$(STAMP): pyproject.toml
	@echo "creating $(VENV) and installing navd (log: $(VENV)/install.log)..."
	$(PYTHON) -m venv $(VENV)
	@$(BIN)/pip install --upgrade pip > $(VENV)/install.log 2>&1 || (cat $(VENV)/install.log; false)
	@$(BIN)/pip install -e '.[test]' >> $(VENV)/install.log 2>&1 || (cat $(VENV)/install.log; false)
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/navd demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# the fast lane: the unit tests without the slow ones (no processes, no zenoh), well under a minute
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" tests/unit

lint: $(STAMP)
	$(BIN)/ruff check .

# mypy: strict on the pure cores, checked on the shell (pyproject.toml [tool.mypy])
typecheck: $(STAMP)
	$(BIN)/mypy

check: lint typecheck

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

# The robot install (user, groups, /etc/navd, users file, hardened unit, check-config, start):
# `sudo make install`; `make install ARGS="--root DIR"` into a staging root.
install:
	sh scripts/install.sh $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
