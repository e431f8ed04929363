"""The ``riskmppi`` command line. One module per subcommand in ``planner/commands/``.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``
and keeps heavy imports inside ``run``. Bad input ends with one ``error: ...`` line and exit
status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

__all__ = ["main", "COMMANDS"]

#: A number or comma-separated numbers with a leading minus sign (``-0.1,0.2,0.3``): an
#: argument, not an option. argparse only knows single negative numbers; every parser of the CLI
#: gets this matcher so that coordinate lists with negative entries work in every documented form.
NEGATIVE_NUMBERS = re.compile(
    r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$"
)

#: subcommand name -> module under planner.commands
COMMANDS: dict[str, str] = {
    "scene": "scene",
    "risk": "risk",
    "certify": "certify",
    "plan": "plan",
    "collect": "collect",
    "train": "train",
    "evaluate": "evaluate",
    "view": "view",
    "fit": "fit",
    "experiment": "experiment",
}


def build_parser(commands=None) -> argparse.ArgumentParser:
    """The whole parser; with ``commands`` (names), only those subcommands' options are added
    (the others are listed with their help line): a command module's ``add_arguments`` may import what its
    defaults come from (``collect``: the collection's settings, with torch and the loop), and no
    other command should wait for that (``riskmppi --help`` and ``riskmppi scene`` took 5.5 s)."""
    parser = argparse.ArgumentParser(
        prog="riskmppi",
        description="Risk-bounded trajectory generation for manipulators under uncertainty.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(f"planner.commands.{module_name}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        p._negative_number_matcher = NEGATIVE_NUMBERS  # see NEGATIVE_NUMBERS
        if commands is None or name in commands:
            module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


NO_WARP = {None, "scene"}  # commands that never launch a Warp kernel (they start faster without it)


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), if it is one."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def main(argv: list[str] | None = None) -> int:
    from planner.errors import user_errors
    from scenes.errors import SceneError

    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_of(argv)
    parser = build_parser([] if command is None else [command])  # `riskmppi --help`: the list only
    args = parser.parse_args(argv)
    if command not in NO_WARP:
        import kernels

        kernels.init_warp()  # before any kernel does it: no missing-driver line on a CPU machine
    try:
        return int(args._run(args) or 0)
    except user_errors() as exc:
        text = str(exc)
        if isinstance(exc, OSError) and exc.filename and exc.strerror:  # not "[Errno 2] ...: 'name'"
            text = f"{exc.filename}: {exc.strerror}"
        elif isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
            text = f"{exc.filename}: {text}"
        scene = getattr(args, "scene", None)
        if isinstance(exc, SceneError) and exc.file is None and scene:  # raised past the loader (meshing)
            text = f"file {scene}, {text}" if (exc.prim or exc.attribute) else f"file {scene}: {text}"
        print(f"riskmppi {args.command}: error: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
