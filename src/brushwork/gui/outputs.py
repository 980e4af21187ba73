"""What a compile writes beside the level, and how a cancelled compile puts the folder back.

Each stage writes its files atomically, but a compile cancelled between two stages would
still leave a finished LEVEL.bsp without its vis or light, next to an older LEVEL.lit. So
the window keeps the previous outputs (as hard links, which cost nothing) while it compiles;
on Cancel every output this run wrote is removed and the previous one, if any, comes back.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

# every file a compile may write beside LEVEL.bsp (.visstate: vis's resume state)
SUFFIXES = (".bsp", ".prt", ".pts", ".lit", ".visstate")
BACKUP_TAG = ".brushwork-backup"


def output_paths(bsp_path: Path) -> list[Path]:
    """LEVEL.bsp and the files beside it that the stages write."""
    return [bsp_path.with_suffix(s) for s in SUFFIXES]


def _identity(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


@dataclass
class OutputGuard:
    """The outputs of one compile as they were before it started."""

    paths: list[Path]
    before: dict[Path, tuple[int, int, int] | None] = field(default_factory=dict)
    backups: dict[Path, Path] = field(default_factory=dict)

    @classmethod
    def start(cls, bsp_path: Path) -> OutputGuard:
        """Remember the current outputs; keep a copy of each one that exists."""
        guard = cls(output_paths(Path(bsp_path)))
        for p in guard.paths:
            guard.before[p] = _identity(p)
            if guard.before[p] is None:
                continue
            backup = p.with_name("." + p.name + BACKUP_TAG)
            try:
                backup.unlink(missing_ok=True)
                try:
                    os.link(p, backup)   # the stages replace files by rename: the link
                except OSError:          # keeps the old contents
                    shutil.copy2(p, backup)
                guard.backups[p] = backup
            except OSError:
                pass                     # cannot keep it: a cancel will only remove
        return guard

    def written(self) -> list[Path]:
        """Outputs created or replaced since `start`."""
        return [p for p in self.paths if _identity(p) != self.before[p]]

    def restore(self) -> list[Path]:
        """Undo this compile: remove what it wrote and bring back what was there before.
        Returns the paths it changed."""
        changed = self.written()
        for p in changed:
            backup = self.backups.pop(p, None)
            if backup is not None and backup.exists():
                os.replace(backup, p)
            else:
                p.unlink(missing_ok=True)
        self.discard()
        return changed

    def discard(self) -> None:
        """The compile is over and stands: drop the copies."""
        for backup in self.backups.values():
            backup.unlink(missing_ok=True)
        self.backups.clear()
