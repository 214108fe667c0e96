# The pipeline's targets (see README.md). Every target depends on `setup`, so a fresh clone needs
# nothing before `make all` or `make test`.
#   CONFIG=<name>      a config in pipeline/conf/ (default: paper; `make smoke` uses smoke)
#   ARGS="k=v ..."     dotted overrides, e.g. ARGS="maps.count=5"

PYTHON  ?= python3.11
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
CONFIG  ?= paper
ARGS    ?=
BASE    ?= HEAD

.PHONY: setup all smoke shipped ship maps train select evaluate tables figures status test diff bench headroom choices clean

setup: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	@touch $(STAMP)

all: setup
	$(PY) -m pipeline all --config $(CONFIG) $(ARGS)

smoke: setup
	$(PY) -m pipeline all --config smoke $(ARGS)

# the tables and figures from the policies committed in results/reference/policies/, no training
shipped: setup
	$(PY) -m pipeline all --config $(CONFIG) evaluate.policies=shipped $(ARGS)

# commit a config's selected policies (training them first where not cached) as shipped ones
ship: setup
	$(PY) -m pipeline ship --config $(CONFIG) $(ARGS)

maps train select evaluate tables figures status bench headroom choices: setup
	$(PY) -m pipeline $@ --config $(CONFIG) $(ARGS)

# REF=1 compares with results/reference/$(CONFIG).json at BASE instead of rerunning BASE
diff: setup
	$(PY) -m pipeline diff --config $(CONFIG) --base $(BASE) $(if $(REF),--reference) $(ARGS)

test: setup
	$(PY) -m pytest -q -n 2 --durations=15

# everything generated; the committed results/reference/ stays
clean:
	rm -rf data paper_figs/*/ .pytest_cache .cache
	find results -mindepth 1 -maxdepth 1 ! -name reference -exec rm -rf {} +
