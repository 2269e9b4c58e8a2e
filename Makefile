# zerocal: the two set-up commands of the README.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,ur]'
	touch $(STAMP)

DEMO_DB := demo/zerocal.db
DEMO := ZEROCAL_DATABASE_URL=sqlite:///$(CURDIR)/$(DEMO_DB) $(BIN)/zerocal

demo: $(STAMP)
	@echo "--- the paper's noisy case (+-0.5 mrad, +-1 mm): the offsets, and a verdict that these 100 contacts predict 0.86 mm over the working volume, above 0.5 mm (exit 9)"
	$(BIN)/zerocal solve examples/cell.toml examples/samples.csv --q-noise 0.0005 --p-noise 0.001; test $$? -eq 9
	rm -rf demo && mkdir demo
	@echo "--- the main job: an 8-hour shift served by the whole service (demo/shift: report, plot)"
	$(BIN)/zerocal demo -o demo/shift
	@echo "--- one calibration end to end on the emulated cell"
	$(BIN)/zerocal calibrate examples/cell.toml
	@echo "--- the service's memory by hand: a robot in the store ($(DEMO_DB))"
	$(DEMO) robot add cell1 --setup examples/cell.toml --driver sim
	$(DEMO) robot check cell1
	$(DEMO) robot calibrate cell1 --reason "first calibration"
	$(DEMO) robot check cell1
	$(DEMO) robot knock cell1 --delta 0,0,0,0,0,0.05
	$(DEMO) robot calibrate cell1 --reason "accuracy alarm"; test $$? -eq 9  # parked: exit 9
	$(DEMO) robot activate cell1 2 --reason "tool remounted after the crash, inspected"
	$(DEMO) robot rollback cell1 --reason "back to the first calibration"
	$(DEMO) robot versions cell1
	$(DEMO) robot export cell1 --urdf demo/cell1.urdf

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

# Two workers (the CI machine's two cores), a test module a unit (--dist loadscope):
# module fixtures (a served store, an OPC UA server, the demo's shift) are made once.
# Not loadgroup: pytest-xdist 3.8 marks a group by rewriting item._nodeid, which
# pytest 9 no longer reads, so xdist_group marks were silently ignored. The tests
# that bind ur-rtde's fixed ports (marker ur_ports) run after them, one at a time.
PYTEST_WORKERS ?= 2

test: lint
	$(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist loadscope -m "not ur_ports"
	$(BIN)/pytest -q -m ur_ports

bench: $(STAMP)
	$(BIN)/python bench/solve.py

clean:
	rm -rf $(VENV) demo build *.egg-info .pytest_cache .mypy_cache .ruff_cache
