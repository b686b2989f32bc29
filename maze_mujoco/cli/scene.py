"""``maze-mujoco export-scene``: write a layout's scene as MJCF for ``mujoco.viewer``."""

from __future__ import annotations

import sys

from maze_mujoco.cli.args import ArgumentParser, check_output_file
from maze_mujoco.layout import load_layout
from maze_mujoco.scene import export_scene


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Write the scene; one ``PROG: error:`` line and status 2 on bad input."""
    parser = ArgumentParser(
        prog=prog,
        description="Write the maze scene of a layout as a standalone MJCF file; open it with "
        "`python -m mujoco.viewer --mjcf FILE`.",
    )
    parser.add_argument(
        "--layout", default="seed", help="a layout name, a text map or a file (default: seed)"
    )
    parser.add_argument(
        "-o", "--output", default="maze.xml", help="the MJCF file to write (default: maze.xml)"
    )
    args = parser.parse_args(argv)
    try:
        layout = load_layout(args.layout)
        out = check_output_file(args.output)
        export_scene(layout, out)
    except (ValueError, OSError) as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({layout.n_rows}x{layout.n_cols} layout {layout.name!r})")
    return 0
