"""The ``maze-mujoco`` command, and command lines built from typed dataclass configs.

A config is a dataclass whose fields carry a docstring each (a string literal right below the
field, as in CleanRL and tyro); :func:`parse_config` turns it into ``--flag`` options whose help
is that docstring, so the code and ``--help`` never disagree.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import os
import sys
import tempfile
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, NoReturn, TypeVar

C = TypeVar("C")

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("maze_mujoco.train:main", "train the DQN (the same as python train.py)"),
    "evaluate": ("maze_mujoco.train:evaluate_main", "evaluate a checkpoint, print its policy"),
    "render": ("maze_mujoco.video:main", "render episodes of a checkpoint to an mp4 video"),
    "record": ("maze_mujoco.recording:main", "record episodes to a Rerun .rrd file"),
    "export-scene": ("maze_mujoco.scene:main", "write a layout's scene as a standalone MJCF"),
}


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, but a bad flag is one line, ``PROG: error: ...``, and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def check_output_file(path: str | os.PathLike) -> Path:
    """Raise ``ValueError`` unless a file can be created at ``path``; before any work is done."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"cannot write {path}: it is a folder")
    if not path.parent.is_dir():
        raise ValueError(f"cannot write {path}: {path.parent} is not a folder")
    try:  # the one sure test of a folder's permissions, read-only mounts and quotas included
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ValueError(f"cannot write {path}: {err.strerror or err}") from None
    return path


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (and of its dataclass bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _scalar_type(annotation: Any) -> tuple[type, bool]:
    """The argparse type of an annotation and whether ``None`` is allowed."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def add_config_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add one ``--flag`` per field of the dataclass ``cls``, documented by its docstring.

    Fields first declared in a dataclass base (say the agent's hyperparameters under the
    trainer's config) are listed in a group of their own, titled by that base's docstring.
    """
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    owner: dict[str, type] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            for name in vars(klass).get("__annotations__", {}):
                owner.setdefault(name, klass)
    groups: dict[type, Any] = {cls: parser}
    for f in sorted(dataclasses.fields(cls), key=lambda f: owner.get(f.name, cls) is not cls):
        if not f.init or f.metadata.get("cli") is False:
            continue
        klass = owner.get(f.name, cls)
        if klass not in groups:
            title = (inspect.getdoc(klass) or klass.__name__).splitlines()[0]
            groups[klass] = parser.add_argument_group(title.rstrip("."))
        target = groups[klass]
        kind, optional = _scalar_type(hints[f.name])
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        help_text = docs.get(f.name, "").replace("%", "%%")
        choices = f.metadata.get("choices")
        if kind is bool:
            target.add_argument(
                flag,
                action=argparse.BooleanOptionalAction,
                default=default,
                help=f"{help_text} (default: {default})",
            )
            continue
        target.add_argument(
            flag,
            type=_none_or(kind) if optional else kind,
            default=default,
            choices=choices,
            metavar=kind.__name__.upper() if not choices else None,
            help=f"{help_text} (default: {default})",
        )


def _none_or(kind: type):
    def convert(text: str):
        return None if text.lower() == "none" else kind(text)

    convert.__name__ = kind.__name__
    return convert


def config_from_args(cls: type[C], args: argparse.Namespace, **overrides: Any) -> C:
    """Build the dataclass ``cls`` from parsed arguments (fields missing there keep defaults)."""
    values = {
        f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)
    }
    values.update(overrides)
    return cls(**values)


def parse_config(cls: type[C], argv: list[str] | None = None, prog: str | None = None) -> C:
    """Parse ``argv`` into the dataclass ``cls``; ``--help`` lists its documented fields."""
    parser = ArgumentParser(
        prog=prog,
        description=inspect.getdoc(cls),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(parser, cls)
    return config_from_args(cls, parser.parse_args(argv))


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
    module, func = SUBCOMMANDS[name][0].split(":")
    return int(
        getattr(importlib.import_module(module), func)(rest, prog=f"maze-mujoco {name}") or 0
    )


if __name__ == "__main__":
    sys.exit(main())
