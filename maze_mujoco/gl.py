"""Can MuJoCo render offscreen here? A probe in a child process, and advice when it cannot.

MuJoCo picks its GL backend when it is first imported and raises on a bad ``MUJOCO_GL``, so
this module does not import it: the commands call :func:`check_gl` before any work, and turn a
failed import into :data:`GL_HELP` too.
"""

from __future__ import annotations

import os
import subprocess
import sys

GL_HELP = (
    "MuJoCo could not create an offscreen OpenGL context (MUJOCO_GL={backend!r}): {error}\n"
    "To render without a display, install EGL and Mesa (Debian/Ubuntu: "
    "apt-get install libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl, which maze_mujoco picks "
    "by itself when DISPLAY is unset; or set MUJOCO_GL=osmesa (apt-get install libosmesa6, "
    "pip install pyopengl) or, with a display, MUJOCO_GL=glfw."
)


GL_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco/>")
with mujoco.Renderer(model, 8, 8) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
"""
"""Creates, uses and frees a tiny offscreen renderer: what :func:`check_gl` runs apart."""

GL_PROBE_TIMEOUT = 60.0
"""Seconds the probe may take (importing mujoco and starting Mesa) before it counts as hung."""


def check_gl(timeout: float = GL_PROBE_TIMEOUT) -> str:
    """Check that MuJoCo can render offscreen here; return MUJOCO_GL or raise RuntimeError.

    The probe runs in a child process: a GL context once made in this process would be
    inherited, broken, by forked workers (EGL under a forked ``AsyncVectorEnv`` hangs), and a
    crashing driver takes down only the child.
    """
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        probe = subprocess.run(
            [sys.executable, "-c", GL_PROBE], capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        error = f"creating a renderer did not finish in {timeout:g} s"
    else:
        if probe.returncode == 0:
            return backend or "default"
        lines = probe.stderr.strip().splitlines()
        error = lines[-1] if lines else f"the probe died with exit status {probe.returncode}"
    raise RuntimeError(GL_HELP.format(backend=backend, error=error))
