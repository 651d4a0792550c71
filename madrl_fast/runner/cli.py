"""The training command line, generated from ``RunConfig`` and every learner's config.

Each dataclass field is one flag (``--batch-size`` for ``batch_size``); its help is the field's
docstring, so every option is documented once, where it is defined.  ``--help`` groups the
flags: the run's, then one group per learner.  A learner's flags are accepted only with its
``--algo``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from typing import Any, Literal

from madrl_fast.algos.base import ALGOS, LearnerConfig, learner_class
from madrl_fast.runner.config import RUN_CONTROL_FIELDS, RunConfig

ALIASES = {"time_budget_minutes": ("--time-budget",)}


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass: the string literal after each annotated field, in
    the class or a dataclass base (a field redefined in a subclass takes the subclass's)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update(_own_field_docs(klass))
    return docs


def _own_field_docs(cls: type) -> dict[str, str]:
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def parse_env_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (key, value); VALUE via ``ast.literal_eval``, else the raw string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value  # bare words such as map_kind=complex


def add_env_option(parser: Any, help_text: str, **default: Any) -> None:
    """The repeatable ``--env-option KEY=VALUE`` flag (into ``env_options``: a list of pairs);
    ``default=`` when given (the train CLI leaves it to its parser's suppressed defaults)."""
    parser.add_argument(
        "--env-option",
        dest="env_options",
        action="append",
        type=parse_env_option,
        metavar="KEY=VALUE",
        help=help_text,
        **default,
    )


def _scalar_type(hint: Any) -> Any:
    """``X | None`` -> X; other hints unchanged."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if type(None) in typing.get_args(hint) and len(args) == 1:
        return args[0]
    return hint


def _add_fields(group: Any, cls: type, skip: set[str] | frozenset[str] = frozenset()) -> None:
    """One flag per field of the dataclass ``cls`` but those in ``skip`` (unset flags stay
    absent)."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        help_text = f"{docs.get(f.name, '')} (default: {getattr(defaults, f.name)!r})"
        _add_flag(group, f.name, _scalar_type(hints[f.name]), help_text, docs.get(f.name, ""))


def _add_shared_fields(group: Any, owners: dict[str, dict[str, type]]) -> None:
    """One flag for each field that several learner configs have (``owners``: field -> {algo:
    config class}, the same type in each, or Literals, whose choices are merged: each config
    refuses the others' values): its help gives each learner's docstring and default."""
    for name, classes in owners.items():
        hints = {_scalar_type(typing.get_type_hints(cls)[name]) for cls in classes.values()}
        if len(hints) > 1 and all(typing.get_origin(h) is Literal for h in hints):
            choices = [c for h in hints for c in typing.get_args(h)]
            hints = {Literal[tuple(sorted(set(choices)))]}  # type: ignore[misc]
        if len(hints) != 1:
            raise TypeError(f"learner config field {name!r} has different types {hints}")
        by_doc: dict[str, dict[str, Any]] = {}  # learners sharing a docstring share a line
        for algo, cls in classes.items():
            by_doc.setdefault(field_docs(cls).get(name, ""), {})[algo] = getattr(cls(), name)
        parts = []
        for doc, defaults in by_doc.items():
            values = list(defaults.values())
            if all(v == values[0] for v in values):
                default = f"default: {values[0]!r}"
            else:
                default = "defaults: " + ", ".join(f"{a} {v!r}" for a, v in defaults.items())
            parts.append(f"{', '.join(defaults)}: {doc} ({default})")
        _add_flag(group, name, hints.pop(), "; ".join(parts), "")


def _add_flag(group: Any, name: str, hint: Any, help_text: str, doc: str) -> None:
    """The flag of the field ``name`` of type ``hint``."""
    flag = "--" + name.replace("_", "-")
    origin = typing.get_origin(hint)
    names = (flag, *ALIASES.get(name, ()))
    if name == "env_options":
        add_env_option(group, f"{doc} Repeatable.")
    elif name == "algo":
        group.add_argument(flag, choices=sorted(ALGOS), help=help_text)
    elif hint is bool:
        group.add_argument(*names, action=argparse.BooleanOptionalAction, help=help_text)
    elif origin is tuple:
        group.add_argument(*names, nargs="+", type=int, metavar="N", help=help_text)
    elif origin is Literal:
        group.add_argument(*names, choices=typing.get_args(hint), help=help_text)
    elif name == "time_budget_minutes":
        group.add_argument(*names, type=hint, metavar="MINUTES", help=help_text)
    else:
        group.add_argument(*names, type=hint, help=help_text)


def learner_fields(algo: str) -> set[str]:
    return {f.name for f in dataclasses.fields(learner_class(algo).config_class)}


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser with the run's flags and every learner's, grouped."""
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.train",
        description="Train a parameter-sharing learner on a madrl_fast task.",
        argument_default=argparse.SUPPRESS,  # absent flags keep the dataclass default
    )
    _add_fields(parser.add_argument_group("run options"), RunConfig)
    configs = {algo: learner_class(algo).config_class for algo in sorted(ALGOS)}
    owners: dict[str, dict[str, type]] = {}
    for algo, cls in configs.items():
        for f in dataclasses.fields(cls):
            owners.setdefault(f.name, {})[algo] = cls
    shared = {name: classes for name, classes in owners.items() if len(classes) > 1}
    if shared:
        title = "options of several learners (each learner's meaning and default)"
        _add_shared_fields(parser.add_argument_group(title), shared)
    for algo, cls in configs.items():
        group = parser.add_argument_group(f"{algo} options (with --algo {algo})")
        _add_fields(group, cls, skip=set(shared))
    return parser


def parse_args(argv: list[str] | None = None) -> tuple[RunConfig, LearnerConfig | None]:
    """Command-line arguments -> (RunConfig, learner config); argparse exits with a message on
    errors.  On ``--resume`` the learner config is None (the run's saved one is used)."""
    parser = build_parser()
    given = vars(parser.parse_args(argv))
    if "env_options" in given:
        given["env_options"] = dict(given["env_options"])  # a repeated key: the last one wins
    run_names = {f.name for f in dataclasses.fields(RunConfig)}
    run_given = {k: v for k, v in given.items() if k in run_names}
    learner_given = {k: v for k, v in given.items() if k not in run_names}
    if run_given.get("resume") is not None:
        fixed = sorted(set(given) - set(RUN_CONTROL_FIELDS) - {"resume"})
        if fixed:
            flags = ", ".join("--" + name.replace("_", "-") for name in fixed)
            parser.error(
                f"{flags}: cannot be changed on --resume (the run's config.json holds them); "
                f"only {', '.join('--' + n.replace('_', '-') for n in RUN_CONTROL_FIELDS)} can"
            )
    try:
        run = RunConfig(**run_given)
        if run.resume is not None:
            return run, None
        foreign = sorted(set(learner_given) - learner_fields(run.algo))
        if foreign:
            flags = ", ".join("--" + name.replace("_", "-") for name in foreign)
            parser.error(f"{flags}: not an option of --algo {run.algo}")
        return run, learner_class(run.algo).config_class(**learner_given)
    except ValueError as e:
        parser.error(str(e))
        raise  # unreachable: parser.error exits
