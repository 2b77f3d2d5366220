# kstar: `make quickstart` runs the main job, `make test` the test suite. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
# pytest-xdist processes for make test: one per core, one thread each
TEST_WORKERS ?= 2

.PHONY: setup lerobot-env test test-fast lint bench quickstart mutation clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $@

# LeRobot's own code, for the tests that read our exports and write datasets with it (docs/interop.md):
# lerobot 0.4.4 pins torch < 2.11, so it lives in its own environment beside kstar's, without its pins:
# torch 2.14.1 + torchvision 0.29.1 (on x86_64 pip takes them from this machine's disk), torchcodec (its
# video decoder; needs FFmpeg's libraries, from Debian's ffmpeg), the dataset code's own imports, and what
# lerobot.policies imports on the way to ACT (diffusers for GR00T's module, pyserial for its motor buses), and
# msgpack + websockets for kstar.baselines.lerobot_server (a LeRobot policy on kstar's protocol).
LEROBOT_VENV := .venv-lerobot
lerobot-env: $(LEROBOT_VENV)/.installed

$(LEROBOT_VENV)/.installed:
	command -v ffmpeg >/dev/null || (apt-get update -qq && apt-get install -y -qq --no-install-recommends ffmpeg)
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install -q torch==2.14.1 torchvision==0.29.1
	$(LEROBOT_VENV)/bin/pip install -q --no-deps lerobot==0.4.4 torchcodec==0.14.0
	$(LEROBOT_VENV)/bin/pip install -q "datasets<5" "huggingface-hub<0.36" draccus==0.10.0 av "pyarrow>=19,<21" \
		jsonlines einops packaging termcolor "numpy<2" pandas safetensors deepdiff "imageio[ffmpeg]" gymnasium tqdm \
		accelerate "diffusers>=0.33,<0.36" pyserial msgpack websockets
	$(LEROBOT_VENV)/bin/python -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset; import torchcodec, msgpack, websockets"
	touch $@

# the LeRobot environment is built first; where it cannot be, its tests skip and say why
test: setup
	$(MAKE) lerobot-env || echo "warning: the LeRobot environment could not be built; its tests will skip"
	$(BIN)/ruff check src tests benchmarks
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

test-fast: setup
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -m "not slow" -n $(TEST_WORKERS) --dist loadfile

# mutation testing of the core modules against the fast unit tests ([tool.mutmut] in pyproject.toml);
# about 40 minutes on two cores; results in mutants/ and docs/results/mutation.md
mutation: setup
	$(BIN)/pip install -q -e '.[test,mutation]'
	OMP_NUM_THREADS=1 $(BIN)/mutmut run --max-children 2 || true
	$(BIN)/python benchmarks/mutation_report.py --out docs/results/mutation.json

lint: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

quickstart: setup
	$(BIN)/kstar quickstart

bench: setup
	$(BIN)/python benchmarks/bench_graph.py

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) .pytest_cache .ruff_cache
