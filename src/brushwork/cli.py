"""The `brushwork` command: `bsp`, `vis`, `light`, `compile`, `check`, `view`, `gui`.

Each stage module offers `add_arguments(parser)` and `run(args, reporter) -> int`; this file
only wires them up and turns a BrushworkError into one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from brushwork import __version__
from brushwork.errors import BrushworkError, Cancelled

# command -> (module, one-line help)
COMMANDS = {
    "bsp": ("brushwork.bsp.compile", "compile a .map into a .bsp and a .prt (like qbsp)"),
    "vis": ("brushwork.vis.compile", "compute the potentially visible set of a .bsp (like vis)"),
    "light": ("brushwork.light.compile", "compute lightmaps for a .bsp (like light)"),
    "compile": ("brushwork.pipeline", "run bsp, vis and light in one go"),
    "check": ("brushwork.geometry.check", "validate a .bsp from any tool (like bsputil --check)"),
    "view": ("brushwork.viewer", "fly through a compiled level"),
    "gui": ("brushwork.gui", "open the compiler window"),
}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    parser = argparse.ArgumentParser(prog="brushwork",
                                     description="Quake level compiler and viewer.")
    parser.add_argument("--version", action="version", version=f"brushwork {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers = {}
    for name, (_, help_text) in COMMANDS.items():
        subparsers[name] = sub.add_parser(name, help=help_text, description=help_text)
    return parser, subparsers


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser, subparsers = build_parser()
    # Only the chosen command's module is imported, so `brushwork bsp` never loads Qt or GL.
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        parser.print_help() if command is None else parser.parse_args(argv)
        return 0 if command is None else 2
    try:
        module = importlib.import_module(COMMANDS[command][0])
    except ImportError as exc:
        print(f"brushwork {command}: not available: {exc}", file=sys.stderr)
        return 2
    module.add_arguments(subparsers[command])
    args = parser.parse_args(argv)
    from brushwork.console import ConsoleReporter

    reporter = ConsoleReporter(quiet=getattr(args, "quiet", False))
    try:
        return int(module.run(args, reporter) or 0)
    except BrushworkError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
