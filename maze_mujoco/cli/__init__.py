"""The ``maze-mujoco`` command: one subcommand per module of this package, loaded by name.

The command line is the top floor: nothing else in the package imports it. Each subcommand
lives in its own module with a ``main(argv, prog)``; this dispatcher imports only the one asked
for, so ``maze-mujoco --help`` is instant.
"""

from __future__ import annotations

import importlib
import os
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("maze_mujoco.cli.train", "train the DQN (the same as python train.py)"),
    "evaluate": ("maze_mujoco.cli.evaluate", "evaluate a checkpoint, print its policy"),
    "render": ("maze_mujoco.cli.render", "render episodes of a checkpoint to an mp4 video"),
    "record": ("maze_mujoco.cli.record", "record episodes to a Rerun .rrd file"),
    "export-scene": ("maze_mujoco.cli.scene", "write a layout's scene as a standalone MJCF"),
    "sweep": ("maze_mujoco.cli.sweep", "train a grid of seeds, layouts and settings on Ray"),
}


def load_command(module: str, prog: str):
    """Import a subcommand's module; a MuJoCo that cannot start (bad MUJOCO_GL) is advice."""
    try:
        return importlib.import_module(module)
    except RuntimeError as err:
        if "MUJOCO_GL" not in str(err):
            raise
        from maze_mujoco.gl import GL_HELP

        backend = os.environ.get("MUJOCO_GL", "")
        print(f"{prog}: error: {GL_HELP.format(backend=backend, error=err)}", file=sys.stderr)
        return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``maze-mujoco`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    usage = "maze-mujoco COMMAND [--help] [options]\n\ncommands:\n" + "\n".join(
        f"  {name:<13} {text}" for name, (_, text) in SUBCOMMANDS.items()
    )
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: " + usage)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name in ("-V", "--version"):
        from maze_mujoco import __version__

        print(f"maze-mujoco {__version__}")
        return 0
    if name not in SUBCOMMANDS:
        print(f"maze-mujoco: unknown command {name!r}\nusage: {usage}", file=sys.stderr)
        return 2
    return run_command(name, rest, f"maze-mujoco {name}")


def train_script() -> int:
    """``python train.py``: the train command under the script's name."""
    return run_command("train", sys.argv[1:], "train.py")


def run_command(name: str, argv: list[str], prog: str) -> int:
    """Run subcommand ``name`` on ``argv`` as ``prog`` (``train.py`` calls it too)."""
    module = load_command(SUBCOMMANDS[name][0], prog)
    if module is None:
        return 2
    return int(module.main(argv, prog=prog) or 0)
