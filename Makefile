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

# Demo: a small synthetic capture, every stage that exists so far, and a preview picture.
demo: venv
	$(BIN)/hairocl devices
	$(BIN)/hairocl synth $(DEMO)/capture --preset small
	$(BIN)/hairocl info $(DEMO)/capture
	$(BIN)/hairocl sheet $(DEMO)/capture $(DEMO)/preview.png --labels --columns 3
	$(BIN)/hairocl maps $(DEMO)/capture $(DEMO)/result
	$(BIN)/hairocl reconstruct $(DEMO)/capture $(DEMO)/result
	$(BIN)/hairocl evaluate $(DEMO)/result $(DEMO)/capture --json $(DEMO)/result/evaluation.json
	@echo "demo results: $(DEMO)/capture (synthetic capture), $(DEMO)/preview.png (views and masks),"
	@echo "  $(DEMO)/result/maps and masks, $(DEMO)/result/previews/orientation_frame0.png (orientation),"
	@echo "  $(DEMO)/result/strands.npz, report.json and evaluation.json (reconstruction)"

test: venv
	$(BIN)/python -m pytest -q -ra

bench: venv
	$(BIN)/python -m bench all --json bench/results.json

clean:
	rm -rf $(DEMO) build dist *.egg-info
