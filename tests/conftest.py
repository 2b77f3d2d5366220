import os
import subprocess
import sys

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def panda_pair():
    from kstar.robots import load_robot

    return load_robot("panda_pair")


@pytest.fixture(scope="session")
def aloha():
    from kstar.robots import load_robot

    return load_robot("aloha")


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    """Two lowdim lift_ball demonstrations (seeds 0, 1), no cameras; shared, never written to (a test file
    with a store of its own defines its own ``store``)."""
    from kstar.data.collect import collect

    out = tmp_path_factory.mktemp("lowdim") / "lift"
    collect("lift_ball", 2, out, seed=0, cameras=())
    return out


@pytest.fixture(scope="session")
def robot_only_store(tmp_path_factory):
    """Two robot-only lift_ball demonstrations (seeds 0, 1) with the front and left wrist RGB-D cameras at
    32 px, as a real robot records them (no object or simulator state); shared, never written to."""
    from kstar.data.collect import collect

    out = tmp_path_factory.mktemp("robot_only") / "lift"
    collect("lift_ball", 2, out, seed=0, image_size=32, cameras=("front", "wrist_left"), frame_stride=10,
            robot_only=True)  # fmt: skip
    return out


@pytest.fixture
def other_process():
    """A live process that is not this one (to hold a lock), and its lock-file record."""
    import socket

    from kstar.locks import _start_time

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield proc, {"host": socket.gethostname(), "pid": proc.pid, "started": _start_time(proc.pid)}
    proc.kill()
    proc.wait()


@pytest.fixture(scope="session")
def benchmark_script():
    """``benchmark_script(NAME)``: ``benchmarks/NAME.py`` as a module (``benchmarks/`` is no package)."""
    import importlib.util
    from pathlib import Path

    def load(name: str):
        path = Path(__file__).parents[1] / "benchmarks" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
