# One-command set-up: every target creates .venv when it is missing or older than pyproject.toml.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@bash .ci/system-deps.sh
	@test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/slam demo

# Single-process tests two at a time (a file per worker), then those that spawn processes or
# pace in real time alone: they wait on other processes, and a busy core would make them late.
test: $(STAMP)
	@status=0; \
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile -m "not processes" || status=1; \
	$(VENV)/bin/python -m pytest -q -m processes || status=1; \
	exit $$status

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	taskset -c 0 $(VENV)/bin/python -m benchmarks.estimator_bench

clean:
	rm -rf $(VENV)
