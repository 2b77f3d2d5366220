import os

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
