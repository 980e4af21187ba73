"""The bsp stage's options, declared once: the record the stage takes and the command-line
options that fill it, shared by `brushwork bsp`, `brushwork compile` and the window.

Kept apart from compile.py so that reading the options imports nothing heavy.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, fields
from pathlib import Path


@dataclass
class QbspOptions:
    wadpath: list[Path] = field(default_factory=list)
    output: Path | None = None       # the .bsp to write; default beside the map
    noclip: bool = False
    bsp2: bool = False               # write BSP2 even when BSP29 would do
    onepass: bool = False            # build the tree once (faster, more leaves)
    leaktest: bool = False           # a leak is a failure: exit 1, no .bsp written
    keepspawnerrors: bool = False    # keep entities the stock game code deletes at spawn


def add_options(parser) -> None:
    """Every QbspOptions field but `output` (a positional), in ericw-tools' spelling
    (`-wadpath`) and in the long one (`--wadpath`)."""
    parser.add_argument("-wadpath", "--wadpath", action="append", type=Path, default=[],
                        metavar="DIR", help="a folder to look for wads in (repeatable)")
    parser.add_argument("-noclip", "--noclip", action="store_true",
                        help="leave out the clip hulls")
    parser.add_argument("-bsp2", "--bsp2", action="store_true",
                        help="write BSP2 even when the level fits BSP29")
    parser.add_argument("-onepass", "--onepass", action="store_true",
                        help="build the tree once, not twice: faster, but more leaves")
    parser.add_argument("-leaktest", "--leaktest", action="store_true",
                        help="make a leak a failure: write the point file, no .bsp, exit 1")
    parser.add_argument("-keepspawnerrors", "--keepspawnerrors", action="store_true",
                        help="keep the entities that Quake's own game code deletes at spawn "
                        "(a path_corner without a targetname, ...), for a mod that uses them")


def options_from(args: argparse.Namespace) -> QbspOptions:
    """The QbspOptions that `add_options` (and the `output` positional) parsed."""
    return QbspOptions(**{f.name: getattr(args, f.name) for f in fields(QbspOptions)})
