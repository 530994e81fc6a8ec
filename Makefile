# The two commands of the README:
#   make demo   creates .venv, installs veg, and runs the main job
#   make test   creates .venv if missing and runs the tests
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out
TASK   ?= push-straight

.PHONY: demo test bench bench-quick install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first, pinned: the CPU build; an open range would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/veg demo record --task $(TASK) --out $(OUT)/demo-$(TASK).mcap --preview $(OUT)/demo-$(TASK).png
	$(BIN)/veg info $(OUT)/demo-$(TASK).mcap

test: $(STAMP)
	$(BIN)/python -m pytest

bench-quick: $(STAMP)
	for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b --quick || exit 1; done

bench: $(STAMP)
	for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
