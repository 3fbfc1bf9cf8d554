"""`tract` console script: a thin argparse front over the library.

Each subcommand lives in the module that owns the concept and exposes ``configure(parser)`` and
``run(args) -> int``. Modules are imported lazily so that `tract --help` stays fast.
A :class:`~tract_core.errors.UsageError` (or a missing/existing path)
becomes a one-line reason on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tract_core.errors import UsageError

COMMANDS: dict[str, tuple[str, str]] = {
    "demos": ("tract_core.data.demos", "generate scripted-expert demonstrations (LeRobot v3.0)"),
    "train": ("tract_core.train.cli", "train ACT, ACT+phase, flat or routed TRACT"),
    "eval": ("tract_core.eval.cli", "closed-loop evaluation: Table I, wiping figure, recordings"),
    "audit": ("tract_core.eval.audit", "frozen-replay mechanism audit of a checkpoint"),
    "serve": ("app.cli", "live dashboard (FastAPI + viser)"),
    "bench": ("tract_core.bench", "benchmarks printing JSON (sim, policy, eval, serve)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tract", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name in _requested_commands():
            importlib.import_module(module).configure(p)
    return parser


def _requested_commands() -> set[str]:
    return {a for a in sys.argv[1:3] if a in COMMANDS}


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    parser = build_parser()
    args = parser.parse_args()
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except (UsageError, FileNotFoundError, FileExistsError) as exc:
        print(f"tract {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tract {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
