"""Command lines built from typed dataclass configs: every field a flag, its docstring the help.

A config is a dataclass whose fields carry a docstring each (a string literal right below the
field, as in CleanRL and tyro); :func:`add_config_arguments` turns it into ``--flag`` options
whose help is that docstring, so the code and ``--help`` never disagree. A field whose type is
itself a dataclass nests: its fields become ``--field.sub-field`` flags in a group of their own,
and :func:`config_from_args` builds the nested dataclass back.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import tempfile
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, NoReturn, TypeVar

C = TypeVar("C")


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


def _scalar_type(annotation: Any) -> tuple[Any, bool]:
    """The argparse type of an annotation and whether ``None`` is allowed."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def add_config_arguments(
    parser: argparse.ArgumentParser, cls: type, prefix: str = "", group: Any = None
) -> None:
    """Add one ``--flag`` per field of the dataclass ``cls``, documented by its docstring.

    Fields first declared in a dataclass base (say the agent's hyperparameters under the
    trainer's config) are listed in a group of their own, titled by that base's docstring; a
    dataclass-typed field adds its own fields as ``--name.field`` flags, in a group titled by
    the field's docstring. A ``choices`` entry in a field's metadata restricts its values; a
    field with ``metadata={"cli": False}`` is left out.
    """
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    owner: dict[str, type] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            for name in vars(klass).get("__annotations__", {}):
                owner.setdefault(name, klass)
    groups: dict[type, Any] = {cls: group or parser}
    nested: list[tuple[dataclasses.Field, type]] = []
    for f in sorted(dataclasses.fields(cls), key=lambda f: owner.get(f.name, cls) is not cls):
        if not f.init or f.metadata.get("cli") is False:
            continue
        kind, optional = _scalar_type(hints[f.name])
        if dataclasses.is_dataclass(kind):
            nested.append((f, kind))
            continue
        klass = owner.get(f.name, cls)
        if klass not in groups:
            title = (inspect.getdoc(klass) or klass.__name__).splitlines()[0]
            groups[klass] = parser.add_argument_group(title.rstrip("."))
        _add_field(groups[klass], f, kind, optional, docs.get(f.name, ""), prefix)
    for f, kind in nested:
        title = docs.get(f.name) or (inspect.getdoc(kind) or kind.__name__).splitlines()[0]
        sub = parser.add_argument_group(f"{prefix}{f.name}: {title.rstrip('.')}")
        add_config_arguments(parser, kind, prefix=f"{prefix}{f.name}.", group=sub)


def _add_field(
    target: Any, f: dataclasses.Field, kind: Any, optional: bool, doc: str, prefix: str
) -> None:
    """One field's flag: a ``--x/--no-x`` switch for a bool, a typed option otherwise."""
    flag = "--" + (prefix + f.name).replace("_", "-")
    dest = prefix + f.name
    default = _default(f)
    shown = "none" if default is None else default
    # A docstring that says what its default means keeps its own words.
    help_text = doc.replace("%", "%%") + ("" if "(default:" in doc else f" (default: {shown})")
    if kind is bool:
        target.add_argument(
            flag,
            dest=dest,
            action=argparse.BooleanOptionalAction,
            default=default,
            help=help_text,
        )
        return
    choices = f.metadata.get("choices")
    if choices is not None:
        choices = [c for c in choices if c is not None]
        metavar = "{" + ",".join(map(str, choices)) + "}"
        target.add_argument(
            flag,
            dest=dest,
            type=_choice(choices, optional),
            default=default,
            metavar=metavar,
            help=help_text,
        )
        return
    target.add_argument(
        flag,
        dest=dest,
        type=_none_or(kind) if optional else kind,
        default=default,
        metavar=kind.__name__.upper(),
        help=help_text,
    )


def _none_or(kind: type):
    def convert(text: str):
        return None if text.lower() == "none" else kind(text)

    convert.__name__ = kind.__name__
    return convert


def _choice(choices: list[Any], optional: bool):
    """A converter that accepts only ``choices`` (and ``none`` if the field is optional)."""
    kind = type(choices[0]) if choices else str

    def convert(text: str):
        if optional and text.lower() == "none":
            return None
        value = kind(text)
        if value not in choices:
            raise argparse.ArgumentTypeError(
                f"invalid choice: {text!r} (choose from {', '.join(map(str, choices))})"
            )
        return value

    convert.__name__ = "choice"
    return convert


def config_from_args(
    cls: type[C], args: argparse.Namespace, prefix: str = "", **overrides: Any
) -> C:
    """Build the dataclass ``cls`` from parsed arguments (fields missing there keep defaults)."""
    values: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind, _ = _scalar_type(hints[f.name])
        if dataclasses.is_dataclass(kind):
            values[f.name] = config_from_args(kind, args, prefix=f"{prefix}{f.name}.")
        elif hasattr(args, prefix + f.name):
            values[f.name] = getattr(args, prefix + f.name)
    values.update(overrides)
    return cls(**values)


def flat_fields(cls: type, prefix: str = "") -> list[str]:
    """Every flag's destination of :func:`add_config_arguments`, nested ones as ``a.b``."""
    names: list[str] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind, _ = _scalar_type(hints[f.name])
        if dataclasses.is_dataclass(kind):
            names += flat_fields(kind, prefix=f"{prefix}{f.name}.")
        else:
            names.append(prefix + f.name)
    return names


def config_parser(cls: type, prog: str | None, **kwargs: Any) -> ArgumentParser:
    """A parser whose description is ``cls``'s docstring, with a flag per field of ``cls``."""
    parser = ArgumentParser(
        prog=prog,
        description=inspect.getdoc(cls),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        **kwargs,
    )
    add_config_arguments(parser, cls)
    return parser
