# Two entry points, both working on a fresh machine with only Python 3.11+ and make:
#   make demo  -- set up .venv from the lock, run one default episode (SE, 2 escorts), write out/
#   make test  -- set up .venv from the lock, run the test suite (slow tests excluded)
#   make lint  -- ruff (style, imports, bug patterns) and mypy (types), as CI runs them
#   make lock  -- re-resolve requirements.lock from pyproject.toml (the only step that picks new versions)
#
# Every install comes from requirements.lock: exact versions with their hashes, for every
# platform and Python >= 3.11 (uv's universal resolution, one version of each package across
# Pythons).  pip itself and the build backend (setuptools) are locked too, and the project is
# installed without dependencies and without build isolation, so nothing is fetched unpinned.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
LOCK   := requirements.lock
UV     := uv==0.13.15
LOCK_EXTRAS := --extra test --extra lint
# not --extra peer: crocoddyl (the iLQR peer) is installed by hand in a venv of its own (docs/solvers.md)

.PHONY: demo test lint lock test-slow bench calibrate figures clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# The venv's own pip installs the lock (pip's locked version among it), then the project
# itself, with no dependencies and the locked setuptools (no build isolation).
# PIP_CONSTRAINT= : a machine-wide pip constraint file has no say over the lock.
$(STAMP): pyproject.toml $(LOCK) | $(BIN)/python
	PIP_CONSTRAINT= $(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	PIP_CONSTRAINT= $(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

# The one step that picks new versions.  The lock tool is pinned and installed into .venv;
# requirements-build.in adds pip and the build backend to pyproject's dependencies.
lock: | $(BIN)/python
	PIP_CONSTRAINT= $(BIN)/python -m pip install --quiet '$(UV)'
	$(BIN)/uv pip compile pyproject.toml requirements-build.in $(LOCK_EXTRAS) --universal --fork-strategy fewest \
		--python-version 3.11 --generate-hashes --no-header --quiet -o $(LOCK).new
	{ echo '# The exact version (and hashes) of every package escortopt installs, made by "make lock":'; \
	  echo '# $(UV) pip compile pyproject.toml requirements-build.in $(LOCK_EXTRAS) --universal'; \
	  echo '# --fork-strategy fewest --python-version 3.11 --generate-hashes.  Edit pyproject.toml, then'; \
	  echo '# run "make lock"; never edit this file by hand (tests/test_lock.py checks the two agree).'; \
	  cat $(LOCK).new; } > $(LOCK)
	rm -f $(LOCK).new

demo: $(STAMP)
	$(BIN)/escortopt run --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python tools/typecheck.py

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow || [ $$? -eq 5 ]  # 5: no slow tests collected

bench: $(STAMP)
	$(BIN)/escortopt bench

calibrate: $(STAMP)
	$(BIN)/escortopt calibrate --resume

# every study at full size and its figure (several hours on 2 cores: the search and moving studies alone
# take about 70 and 90 minutes); --resume continues a cut run (from results.jsonl: a fresh clone has only
# the gzipped stores, so it runs every study again)
figures: $(STAMP)
	$(BIN)/escortopt study fig3 --full --out paper_figs/results/fig3 --resume
	$(BIN)/escortopt study fig4 --out paper_figs/results/fig4 --resume
	$(BIN)/escortopt study estimators --envs 20 --out paper_figs/results/estimators --resume
	gzip -kf paper_figs/results/estimators/results.jsonl
	$(BIN)/escortopt study solvers --full --out paper_figs/results/solvers --resume
	$(BIN)/escortopt study comms --full --out paper_figs/results/comms --resume
	gzip -kf paper_figs/results/comms/results.jsonl
	$(BIN)/escortopt study vehicles --full --out paper_figs/results/vehicles --resume
	gzip -kf paper_figs/results/vehicles/results.jsonl
	$(BIN)/escortopt study samplers --full --out paper_figs/results/samplers --resume
	gzip -kf paper_figs/results/samplers/results.jsonl
	$(BIN)/escortopt study samplers --tune --envs 50 --out paper_figs/results/samplers-tuning --resume
	gzip -kf paper_figs/results/samplers-tuning/results.jsonl
	$(BIN)/escortopt study pa-failures --full --out paper_figs/results/pa-failures --resume
	gzip -kf paper_figs/results/pa-failures/results.jsonl
	$(BIN)/escortopt study collisions --of paper_figs/results/fig3 --out paper_figs/results/collisions --fresh
	$(BIN)/escortopt study search --full --out paper_figs/results/search --resume
	gzip -kf paper_figs/results/search/results.jsonl
	$(BIN)/escortopt study search --leftover 10 --out paper_figs/results/search
	# the search study's tuning rounds, each its teams on its environments (studies/search_rounds/round-N.toml;
	# rounds 6 and 7 are retired: they run at git tag experiments/escort-screens)
	for round in 1 2 3 4 5; do \
		$(BIN)/escortopt study search --tune --round $$round --out paper_figs/results/search-tuning --resume || exit 1; \
	done
	gzip -kf paper_figs/results/search-tuning/results.jsonl
	$(BIN)/escortopt study collisions --of paper_figs/results/search --where escorts=1 --where method=se \
		--where estimator=closed --where team= --out paper_figs/results/search-collisions --fresh
	# moving objects: the cells the stored study holds (the full grid, --full alone, is about 8 core-hours);
	# the speed-0 cells are copied from the Fig. 3 store (the same runs)
	$(BIN)/escortopt study moving --full --speeds 0 --escorts 1 --methods mi-ucb,si,se --no-pursuers \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 0 --escorts 2,3 --methods se --no-pursuers \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 1.0 --escorts 1 --out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 0.5 --escorts 1 --methods si,se --no-pursuers \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 0.25 --escorts 1 --methods se --no-pursuers \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 0.5 --escorts 2 --methods se --no-pursuers \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 1.0 --escorts 2 --methods mi-ucb,si,se \
		--out paper_figs/results/moving --resume
	$(BIN)/escortopt study moving --full --speeds 1.0 --escorts 3 --methods se --out paper_figs/results/moving --resume
	gzip -kf paper_figs/results/moving/results.jsonl
	# escorts that protect in a moving world (about 40 min on 2 cores)
	$(BIN)/escortopt study protect --full --out paper_figs/results/protect --resume
	gzip -kf paper_figs/results/protect/results.jsonl
	$(BIN)/python paper_figs/fig3.py
	$(BIN)/python paper_figs/fig4.py
	$(BIN)/python paper_figs/estimators.py
	$(BIN)/python paper_figs/solvers.py
	$(BIN)/python paper_figs/comms.py
	$(BIN)/python paper_figs/vehicles.py
	$(BIN)/python paper_figs/samplers.py
	$(BIN)/python paper_figs/search.py
	$(BIN)/python paper_figs/moving.py
	$(BIN)/python paper_figs/protect.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .mypy_cache .ruff_cache build *.egg-info
