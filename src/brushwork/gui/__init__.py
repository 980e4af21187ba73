"""`brushwork gui [LEVEL.map]`: the compiler window (PySide6).

For people who would rather click than type: choose a map and the options of each stage,
watch the stages run on a worker thread, browse the level's entities and its BSP tree, read
the log, and open the result in the viewer. Qt is imported only when the window opens.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from brushwork.progress import Reporter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", type=Path, nargs="?", help="a .map to open (optional)")


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    try:
        from PySide6.QtWidgets import QApplication
    except ImportError as exc:
        print(f"brushwork gui: PySide6 is not available: {exc}", file=sys.stderr)
        return 2
    from brushwork.gui.window import MainWindow

    app = QApplication.instance() or QApplication([sys.argv[0] if sys.argv else "brushwork"])
    app.setOrganizationName("brushwork")
    app.setApplicationName("brushwork")
    window = MainWindow()
    if getattr(args, "map", None) is not None:
        window.open_map(args.map)
    window.show()
    return int(app.exec())
