"""`demograsp <command>`: one sub-command per pipeline stage.

Sub-commands live in `demograsp/commands/*.py`; each module defines
`register(subparsers) -> None` that adds its parsers and sets `func` (a callable taking the
parsed `argparse.Namespace` and returning an exit code). Modules are discovered, so a stage adds
its commands without editing this file. DemograspError becomes one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from demograsp.errors import DemograspError


def build_parser() -> argparse.ArgumentParser:
    import demograsp.commands as commands_pkg

    parser = argparse.ArgumentParser(
        prog="demograsp",
        description="Learn grasping skills from stereo video + speech of a human demonstrator.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"demograsp.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except DemograspError as exc:
        print(f"demograsp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"demograsp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
