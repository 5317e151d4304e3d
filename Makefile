# facadebot: the two commands a newcomer needs are `make test` and `make demo`.
# Both create .venv from nothing when it is missing and reinstall only when pyproject.toml
# changed (the stamp file is older than it).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   := out/demo
FACADEBOT_DATA ?= $(abspath ../shared/data)
export FACADEBOT_DATA

.PHONY: test demo bench bench-quick lint format clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

# The system the project is: the simulated mission on the sample campus's Hall A — the
# simulated truck and its devices, a zenoh router, the mosaic worker and the unmodified onboard
# daemon as separate processes, scored against the truth (mission/report.html) — and the
# tools' outputs beside it: the building world, two scan plans, a rendered facade sequence
# and its mosaic.
demo: $(STAMP)
	@mkdir -p $(DEMO)
	$(BIN)/facadebot sim mission --config config/sim.toml --speed 1.5 -o $(DEMO)/mission
	$(BIN)/facadebot world sample -o $(DEMO)/sample_world.geojson
	$(BIN)/facadebot world info $(DEMO)/sample_world.geojson --target "Hall A" | tee $(DEMO)/world_info.txt
	$(BIN)/facadebot world info $(DEMO)/sample_world.geojson --target "Hall A" --json > $(DEMO)/world_info.json
	$(BIN)/facadebot world show $(DEMO)/sample_world.geojson --target "Hall A" -o $(DEMO)/world.png
	$(BIN)/facadebot world export $(DEMO)/sample_world.geojson --target "Hall A" -o $(DEMO)/world_wgs84.geojson
	$(BIN)/facadebot plan $(DEMO)/sample_world.geojson --target "Hall A" --figures -o $(DEMO)/plan
	$(BIN)/facadebot plan $(DEMO)/sample_world.geojson --target "Hall A" --method particle -o $(DEMO)/plan_particle
	$(BIN)/facadebot sim sequence -o $(DEMO)/sequence --seed 1
	$(BIN)/facadebot mosaic $(DEMO)/sequence/frames -o $(DEMO)/mosaic
	@echo "demo output in $(DEMO)/: the simulated mission (mission/report.html — open it in a browser —"
	@echo "  mission.json, track.csv, logs/ of every process, store/ with each wall's mosaic);"
	@echo "  the world (sample_world.geojson, world_info.txt/.json, world.png,"
	@echo "  world_wgs84.geojson) and two scan plans, plan/ (GOODNESSGREEDY + tour, with goodness figures)"
	@echo "  and plan_particle/ (online planner): plan.json, plan.geojson, plan.plan (QGroundControl), plan.png;"
	@echo "  a rendered facade sequence with occluders (sequence/) and its mosaic (mosaic/mosaic.png, median.png, ...)"

bench: $(STAMP)
	$(BIN)/python bench/world.py
	$(BIN)/python bench/planning.py
	$(BIN)/python bench/ekf.py
	$(BIN)/python bench/mosaic.py
	$(BIN)/python bench/drivers.py
	$(BIN)/python bench/sim.py
	$(BIN)/python bench/gcs.py
	$(BIN)/python bench/stream.py
	$(BIN)/python bench/runtime.py

# Every benchmark for a few iterations: proves each one starts and finishes (CI runs it).
bench-quick: $(STAMP)
	$(BIN)/python bench/drivers.py --quick
	$(BIN)/python bench/sim.py --quick
	$(BIN)/python bench/gcs.py --quick
	$(BIN)/python bench/stream.py --quick
	$(BIN)/python bench/runtime.py --quick

lint: $(STAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/ruff format --check src tests bench
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format src tests bench
	$(BIN)/ruff check --fix src tests bench

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache .hypothesis
