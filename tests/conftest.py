"""Shared fixtures: envs are cheap to build, so most tests make their own."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

from maze_mujoco.layout import LAYOUTS  # noqa: E402

# The trainer sets its threads from its config (one by default); agents made directly in tests
# would otherwise take every core, and a network this small is many times slower that way.
torch.set_num_threads(1)

PHYSICAL_LAYOUTS = ["seed", "walls"]


@pytest.fixture(params=sorted(LAYOUTS))
def layout_name(request) -> str:
    return request.param
