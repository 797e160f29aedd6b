# Two commands do all the set-up on a fresh machine:
#   make demo   # venv + install + generate a small SUMO dataset, print what it holds, draw one
#               # scenario, and compare the bundled Int2Planner with constant velocity and IDM on it
#   make test   # venv + install + the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
# CPU build of torch first, so that no dependency pulls a multi-GB CUDA build.
TORCH ?= torch==2.13.0
DEMO ?= out/demo

.PHONY: install demo test lint bench clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

install: $(VENV)/.installed

demo: install
	$(VENV)/bin/int2planner generate --out $(DEMO) --network grid --seed 0 --scenarios 200 --overwrite
	$(VENV)/bin/int2planner info $(DEMO) --json
	$(VENV)/bin/int2planner render --data $(DEMO) \
		--scenario $$($(PY) -c "from int2planner.store import Dataset; print(Dataset('$(DEMO)').ids()[0])") \
		--out $(DEMO)/first_scenario.png
	for p in int2planner constant_velocity idm; do \
		$(VENV)/bin/int2planner evaluate --data $(DEMO) --planner $$p --out $(DEMO)/eval_$$p.json --quiet; \
	done

test: install
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check src tests benchmarks scripts examples
	$(VENV)/bin/ruff format --check src tests benchmarks scripts examples

bench: install
	$(PY) benchmarks/bench_generate.py

clean:
	rm -rf $(VENV) out
