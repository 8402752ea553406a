# hairocl: `make demo` and `make test` each create the virtual environment on demand.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO   ?= demo-out

.PHONY: demo test venv bench clean

$(BIN)/hairocl: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $@

venv: $(BIN)/hairocl

# Demo: a small synthetic capture, reconstructed end to end, its previews and its accuracy.
demo: venv
	$(BIN)/hairocl devices
	$(BIN)/hairocl synth $(DEMO)/capture --preset small
	$(BIN)/hairocl info $(DEMO)/capture
	$(BIN)/hairocl sheet $(DEMO)/capture $(DEMO)/views.png --labels --columns 3
	$(BIN)/hairocl maps $(DEMO)/capture $(DEMO)/maps
	$(BIN)/hairocl reconstruct $(DEMO)/capture $(DEMO)/result
	$(BIN)/hairocl evaluate $(DEMO)/result $(DEMO)/capture --json $(DEMO)/result/evaluation.json
	@echo
	@echo "demo results in $(DEMO)/:"
	@echo "  capture/                    the synthetic capture (views, masks, ground truth)"
	@echo "  views.png                   every view of frame 0 with its labels"
	@echo "  maps/previews/              orientation maps of frame 0"
	@echo "  result/previews/            strands over every view (overlay_*.png), from a new view"
	@echo "                              (newview_*.png), animated (strands.mp4)"
	@echo "  result/strands.usdc         open in usdview, Houdini or Blender; hair/*.hair, strands.ply"
	@echo "  result/evaluation.json      the figures printed above; report.json: timings, counts"

# The suite's files run over TEST_WORKERS processes (pytest-xdist; a file's tests stay
# together, so each module's fixture is built once). Much of a test runs on one core.
TEST_WORKERS ?= 2
test: venv
	$(BIN)/python -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile

bench: venv
	$(BIN)/python -m bench all --json bench/results.json

clean:
	rm -rf $(DEMO) build dist *.egg-info
