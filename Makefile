# springcam: one entry point for a fresh machine.
#   make demo   set up, then plan the bundled example and cut it on the simulated laser
#   make test   set up, then run the whole test suite
#   make lock   resolve the newest versions pyproject.toml allows into requirements.lock
#               (then run `make test`; commit the lock only when the suite is green)
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     ?= out/demo
LOCK    := requirements.lock

.PHONY: install lock demo test test-fast lint bench clean

install: $(STAMP)

# A fresh machine gets exactly the versions the suite passed with: the lock pins every
# package, the project itself is installed on top without resolving anything again.
$(STAMP): pyproject.toml $(LOCK)
	@bash .ci/system-deps.sh
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -U pip setuptools wheel
	$(BIN)/pip install -q -r $(LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	$(BIN)/pip check
	@touch $(STAMP)

lock:
	@bash .ci/system-deps.sh
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q pip-tools
	$(BIN)/pip-compile -q --upgrade --strip-extras --extra dev --no-emit-index-url \
		--no-emit-trusted-host --no-emit-find-links -o $(LOCK) pyproject.toml
	@rm -f $(STAMP)

demo: install
	$(BIN)/python examples/make_examples.py examples/shapes
	$(BIN)/springcam analyze examples/shapes/vase.stl --preview $(OUT)/preview/analyze.png
	$(BIN)/springcam plan examples/shapes/vase.stl --out $(OUT)
	$(BIN)/springcam cut $(OUT) --machine grbl --port "grblsim://?speed=1000" --yes

test: install
	$(BIN)/python -m pytest -q

test-fast: install
	$(BIN)/python -m pytest -q -m "not slow"

lint: install
	$(BIN)/ruff check src tests benchmarks examples

bench: install
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf out .pytest_cache build *.egg-info
