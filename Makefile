# Two commands do all the set-up on a fresh machine:
#   make demo   # venv + install, then the main job on the embedded default (about 5 minutes on
#               # 2 cores): SUMO scenarios, the paper's Fig. 4 for one of them, open-loop evaluation
#               # of the bundled Int2Planner against constant velocity and IDM, closed-loop
#               # simulation of a few 15-s scenarios with Int2Planner and PDM-Closed, and an
#               # offline HTML report with an animation of every episode: out/demo-report/index.html
#   make test   # venv + install + the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
# CPU build of torch first, so that no dependency pulls a multi-GB CUDA build.
TORCH ?= torch==2.13.0
DEMO ?= out/demo
DEMO_CL ?= 4
I2P := $(VENV)/bin/int2planner

.PHONY: install demo test lint bench clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

install: $(VENV)/.installed

demo: install
	$(I2P) generate --out $(DEMO) --network grid --seed 0 --scenarios 200 --overwrite
	$(I2P) info $(DEMO) --json
	$(I2P) render --data $(DEMO) --scenario $$($(PY) -c "from int2planner.store import Dataset; \
		print(Dataset('$(DEMO)').ids()[0])") --planner int2planner --out $(DEMO)/first_scenario.png
	for p in int2planner constant_velocity idm; do \
		$(I2P) evaluate --data $(DEMO) --planner $$p --out $(DEMO)/eval_$$p.json --quiet || exit 1; \
	done
	$(I2P) generate --out $(DEMO)-closed --network grid --seed 0 --scenarios $(DEMO_CL) --horizon-s 15 --overwrite
	for p in int2planner pdm_closed; do \
		$(I2P) simulate --data $(DEMO)-closed --planner $$p --mode nonreactive --workers 2 \
			--save-episodes $(DEMO)-closed/episodes --out $(DEMO)-closed/sim_$$p.json || exit 1; \
	done
	$(I2P) report $(DEMO)-closed/sim_int2planner.json $(DEMO)-closed/sim_pdm_closed.json \
		$(DEMO)/eval_int2planner.json $(DEMO)/eval_constant_velocity.json $(DEMO)/eval_idm.json \
		--animations $(DEMO_CL) --out $(DEMO)-report
	@echo "open $(DEMO)-report/index.html"

test: install
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check src tests benchmarks scripts examples
	$(VENV)/bin/ruff format --check src tests benchmarks scripts examples

bench: install
	$(PY) benchmarks/bench_generate.py

clean:
	rm -rf $(VENV) out
