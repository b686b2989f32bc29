"""Shared fixtures: envs are cheap to build, so most tests make their own."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from maze_mujoco.layout import LAYOUTS  # noqa: E402

PHYSICAL_LAYOUTS = ["seed", "walls"]


@pytest.fixture(params=sorted(LAYOUTS))
def layout_name(request) -> str:
    return request.param
