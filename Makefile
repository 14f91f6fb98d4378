# flexinspect: the two commands a fresh clone needs are `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_RUN := $(VENV)/.installed-run
STAMP_TEST := $(VENV)/.installed-test

.PHONY: demo test bench fixtures schemas clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP_RUN): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(STAMP_RUN)

DEMO_STACK := fixtures/stacks/two-heights

demo: $(STAMP_RUN)
	@mkdir -p out
	@echo "== inspect the paper's scene (Fig. 11) with the three shipped recipes"
	$(BIN)/flexinspect run recipes/*.yaml --simulate fixtures/scenes/paper-fig11.yaml \
		--out out/report.json --images out/images
	@echo "== autofocus on a recorded stack: the paper's hill climbing, then the default search"
	$(BIN)/flexinspect focus $(DEMO_STACK) --roi 0,0,64,96 --search hill_climb
	$(BIN)/flexinspect focus $(DEMO_STACK) --roi 64,0,64,96 --start 4
	$(BIN)/flexinspect curve $(DEMO_STACK) --roi 0,0,64,96 --measure all --plot out/curve-board.png
	@echo "== the simulated station under each light source"
	$(BIN)/python tools/contact_sheet.py fixtures/scenes/paper-fig11.yaml --out out
	@echo "wrote out/report.json, out/images/ (overlays, windows, focus curves),"
	@echo "out/curve-board.png and out/contact_sheet.png"

test: $(STAMP_TEST)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -m "not slow"

bench: $(STAMP_RUN)
	$(BIN)/python bench/measures.py
	$(BIN)/python bench/autofocus.py
	$(BIN)/python bench/simulate.py
	$(BIN)/python bench/fig4_5.py
	$(BIN)/python bench/leads.py
	$(BIN)/python bench/run.py
	$(BIN)/python bench/table1.py

fixtures: $(STAMP_RUN)
	$(BIN)/python tools/make_fixture_stack.py

schemas: $(STAMP_RUN)
	$(BIN)/python tools/write_schemas.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
