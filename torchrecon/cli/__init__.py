"""The ``torchrecon`` command line: one entry point, one subcommand per stage.

Each module in this package that defines ``register(subparsers)`` adds its subcommand(s); the
module sets ``func`` on its parser, which receives the parsed ``argparse.Namespace`` and returns
an exit code. New stages add a module here and nothing else.

User errors (:class:`torchrecon.errors.TorchreconError`, missing files) are printed as one line
on stderr and exit with status 2; no traceback. ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from torchrecon import __version__
from torchrecon.errors import TorchreconError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchrecon",
        description="Capture and reconstruct transparent objects (batched PyTorch).",
    )
    parser.add_argument("--version", action="version", version=f"torchrecon {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (TorchreconError, OSError) as exc:
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"torchrecon {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"torchrecon {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
