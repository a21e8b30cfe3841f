# Two entry points for a fresh machine with only Python 3.11+:
#   make demo   sets up .venv and flies the paper's scenario, ending with a report
#   make test   sets up .venv with the test extra and runs the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test compare clean

$(BIN)/mavctl: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	$(BIN)/python -m mavctl.warm
	touch $@

demo: $(BIN)/mavctl
	$(BIN)/mavctl demo --out out/demo

compare: $(BIN)/mavctl
	$(BIN)/mavctl compare --params params/paper.toml --trajectory infinity --duration 60 --seed 1 --out out/compare

# two stages on two workers: first what runs on simulated time, then the
# modules whose vehicles run on the wall clock (tests/conftest.py)
test: $(BIN)/mavctl
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m 'not realtime'
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m realtime

clean:
	rm -rf $(VENV) out
