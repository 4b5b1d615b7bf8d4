# magnet-bench: `make test` and `make bench` work from a fresh clone; the first
# run creates .venv and installs the project into it (editable).

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch; override on machines that want another build.
TORCH_SPEC ?= torch==2.13.0
STAMP := $(VENV)/.installed-stamp
# rliable, which the aggregates' tests compare with, pins arch<8, and arch 7 does not import beside pandas 3:
# installed without its pins, on the dev extra's arch 8 (docs/statistics.md#aggregates-over-runs).
RLIABLE ?= rliable==1.2.0

.PHONY: help install test lint bench clean

help:
	@echo "make demo    heuristic vs random and vs heuristic, 1,000 games each"
	@echo "make test    run the test suite (pytest -n auto)"
	@echo "make bench   engine speed benchmarks -> results/bench/"
	@echo "make bench-gpu  the learners' ms per team step on a CUDA device, Table 1's GPU-hours"
	@echo "make lint    ruff check"
	@echo "make table1 | figure-baselines | figure-modules | figure-graph-evaluation | figure-graph-loss | figure-graph-vis | paper  [SCALE=...] [WORKERS=N]"
	@echo "make table1-fight | figure-baselines-fight [SCALE=...]  Table 1 and Fig. 2a on the near fight against always stop, gated by rung (f)"
	@echo "make figure-ppo [SCALE=...]   PPO against the heuristic team (an addition to the paper's agents)"
	@echo "make figure-ppo-long [SCALE=...]  PPO's long kickstarted runs against the heuristic team (an addition)"
	@echo "make update-ratio [SCALE=...] DQN's learning per core-second at four update-to-data ratios"
	@echo "make levels  reference levels: static, mover, random, dodger, heuristic, filtered and not, vs the heuristic team [SCALE=...]"
	@echo "make ladder  the learning ladder: which rung each learner reaches (escape, > always stop, > dodger, > 50%) [SCALE=cpu]"
	@echo "make leaderboard  round robin of the levels, filtered and not, and ppo-best: ratings, matrix, heat map [SCALE=cpu] [WORKERS=N]"
	@echo "make smoke   the CI regression suite against results/reference/smoke/ (smoke-update rewrites it)"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[dev]"
	$(PY) -m pip install -q --no-deps "$(RLIABLE)"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -n auto --dist loadgroup -q --durations=40  # the slowest tests, to keep CI's time in view

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .  # the README's and docs' python blocks too

bench: $(STAMP)
	$(PY) -m magnet.bench

# ms per team step of every learner on a CUDA device and Table 1's paper-scale GPU-hours (nothing without one)
.PHONY: bench-gpu
bench-gpu: $(STAMP)
	$(PY) -m magnet.bench gpu

# The README's main command: two 1,000-game tournaments on every core, each printing its table.
# Each run starts afresh in its own folder under results/tournaments/demo-*.
DEMO := results/tournaments/demo
.PHONY: demo
demo: $(STAMP)
	rm -rf $(DEMO)-heuristic-vs-random $(DEMO)-heuristic-vs-heuristic
	$(PY) -m magnet.cli tournament heuristic random --games 1000 --seed 0 --out $(DEMO)-heuristic-vs-random
	@echo
	$(PY) -m magnet.cli tournament heuristic heuristic --games 1000 --seed 0 --out $(DEMO)-heuristic-vs-heuristic

# The paper's tables and figures: each trains what is missing, evaluates and writes results/$(SCALE)/.
SCALE ?= cpu
WORKERS ?=
SUITE_ARGS = --scale $(SCALE) $(if $(WORKERS),--workers $(WORKERS))
PAPER_SUITES := table1 figure-baselines figure-modules figure-graph-evaluation figure-graph-loss figure-graph-vis
.PHONY: table1 table1-fight figure-baselines figure-baselines-fight figure-modules figure-graph-evaluation figure-graph-loss figure-graph-vis levels ladder figure-ppo figure-ppo-long update-ratio paper smoke smoke-update
# figure-ppo, figure-ppo-long: PPO, an addition to the paper's agents (docs/PROTOCOL.md#ppo-suite, #ppo-kickstart); table1-fight and
# figure-baselines-fight: Table 1 and Fig. 2a on the near fight, where the graph reaches the decisions at the cpu
# scale (docs/PROTOCOL.md#table1-fight)
table1 table1-fight figure-baselines figure-baselines-fight figure-modules figure-graph-evaluation figure-graph-loss figure-graph-vis levels ladder update-ratio: $(STAMP)
	$(PY) -m magnet.cli suite $@ $(SUITE_ARGS)

# PPO's suites are named for what they train (suites/ppo.toml, suites/ppo-long.toml), their targets for the figure
figure-ppo: $(STAMP)
	$(PY) -m magnet.cli suite ppo $(SUITE_ARGS)

figure-ppo-long: $(STAMP)
	$(PY) -m magnet.cli suite ppo-long $(SUITE_ARGS)

paper: $(STAMP)
	for s in $(PAPER_SUITES); do $(PY) -m magnet.cli suite $$s $(SUITE_ARGS) || exit 1; done
	$(PY) -m magnet.cli report --scale $(SCALE)

# Every pair of the reference levels (filtered and not) and the kept learned agents: results/$(SCALE)/leaderboard.*
# (docs/leaderboard.md). Pairs already played are read, not replayed.
.PHONY: leaderboard
leaderboard: $(STAMP)
	$(PY) -m magnet.cli leaderboard $(SUITE_ARGS)

# The CI regression suite, compared with results/reference/smoke/smoke.json.
smoke: $(STAMP)
	$(PY) -m magnet.cli suite smoke --scale smoke $(if $(WORKERS),--workers $(WORKERS)) --check --no-progress

smoke-update: $(STAMP)
	rm -rf results/smoke/smoke results/smoke/runs
	$(PY) -m magnet.cli suite smoke --scale smoke $(if $(WORKERS),--workers $(WORKERS)) --update-reference

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
