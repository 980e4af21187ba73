"""Run in a child process by the window tests: opens the compiler window on the platform
that QT_QPA_PLATFORM names (xcb under Xvfb), waits until it is shown, and prints what a user
would see as one JSON object: the platform, the screen, the window's frame, a grab of it.

    python gui_driver.py LEVEL.map
"""

from __future__ import annotations

import json
import sys
import tempfile
import time


def main() -> int:
    from PySide6.QtCore import QSettings, QTimer
    from PySide6.QtWidgets import QApplication

    from brushwork.gui.window import MainWindow

    app = QApplication([sys.argv[0]])
    folder = tempfile.mkdtemp()
    settings = QSettings(f"{folder}/gui.ini", QSettings.Format.IniFormat)
    win = MainWindow(settings)
    win.open_map(sys.argv[1])
    win.show()
    out: dict = {}

    def look() -> None:
        import numpy as np

        screen = win.screen()
        size = screen.size()
        img = screen.grabWindow(0).toImage().convertToFormat(
            screen.grabWindow(0).toImage().Format.Format_RGB888)
        bits = np.frombuffer(img.constBits(), np.uint8)[: img.sizeInBytes()]
        g = win.frameGeometry()
        out.update(platform=QApplication.platformName(), screen=[size.width(), size.height()],
                   frame=[g.x(), g.y(), g.width(), g.height()], visible=win.isVisible(),
                   exposed=bool(win.windowHandle() and win.windowHandle().isExposed()),
                   title=win.windowTitle(), pixels_std=float(bits.std()))
        app.quit()

    start = time.monotonic()

    def wait() -> None:
        """Look once the window is mapped and has painted (or after 30 s, to report it)."""
        handle = win.windowHandle()
        if (handle is not None and handle.isExposed()) or time.monotonic() - start > 30:
            QTimer.singleShot(500, look)  # a moment to paint
        else:
            QTimer.singleShot(100, wait)

    QTimer.singleShot(100, wait)
    app.exec()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
