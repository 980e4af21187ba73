"""The window's remembered state: the options of each stage and the recent files.

Stored with QSettings under the organisation and application "brushwork"; tests hand the
window a QSettings on an ini file of their own instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from PySide6.QtCore import QSettings

from brushwork.bsp.options import QbspOptions
from brushwork.pipeline import CompileOptions

ORGANISATION = "brushwork"
APPLICATION = "brushwork"
MAX_RECENT = 8


def default_settings() -> QSettings:
    return QSettings(ORGANISATION, APPLICATION)


@dataclass
class GuiOptions:
    """What the options panel holds; `to_compile_options` turns it into the pipeline's."""

    fast_vis: bool = False
    novis: bool = False
    nolight: bool = False
    bounce: int | None = None        # None: worldspawn's _bounce, else none
    extra: bool = False
    lights_file: str = ""
    wadpath: list[str] = field(default_factory=list)
    threads: int | None = None       # None: all cores
    cluster: str = ""                # a Dask scheduler or local:N for vis and light; "": none

    def to_compile_options(self) -> CompileOptions:
        return CompileOptions(bsp=QbspOptions(wadpath=[Path(p) for p in self.wadpath]),
                              novis=self.novis,
                              fast_vis=self.fast_vis, nolight=self.nolight,
                              bounce=self.bounce, extra=self.extra,
                              lights_file=Path(self.lights_file) if self.lights_file else None,
                              threads=self.threads, cluster=self.cluster.strip() or None)


def _bool(value, default: bool) -> bool:
    if value is None:
        return default
    if isinstance(value, str):
        return value.lower() in ("1", "true", "yes")
    return bool(value)


def _int_or_none(value) -> int | None:
    try:
        v = int(value)
    except (TypeError, ValueError):
        return None
    return v if v >= 0 else None


def _list(value) -> list[str]:
    if value is None or value == "":
        return []
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def load_options(s: QSettings) -> GuiOptions:
    return GuiOptions(
        fast_vis=_bool(s.value("options/fast_vis"), False),
        novis=_bool(s.value("options/novis"), False),
        nolight=_bool(s.value("options/nolight"), False),
        bounce=_int_or_none(s.value("options/bounce", -1)),
        extra=_bool(s.value("options/extra"), False),
        lights_file=str(s.value("options/lights_file", "") or ""),
        wadpath=_list(s.value("options/wadpath")),
        threads=_int_or_none(s.value("options/threads", -1)) or None,
        cluster=str(s.value("options/cluster", "") or ""),
    )


def save_options(s: QSettings, o: GuiOptions) -> None:
    s.setValue("options/fast_vis", o.fast_vis)
    s.setValue("options/novis", o.novis)
    s.setValue("options/nolight", o.nolight)
    s.setValue("options/bounce", -1 if o.bounce is None else o.bounce)
    s.setValue("options/extra", o.extra)
    s.setValue("options/lights_file", o.lights_file)
    s.setValue("options/wadpath", list(o.wadpath))
    s.setValue("options/threads", -1 if o.threads is None else o.threads)
    s.setValue("options/cluster", o.cluster)
    s.sync()


def load_recent(s: QSettings) -> list[str]:
    return _list(s.value("recent"))[:MAX_RECENT]


def add_recent(s: QSettings, path: str) -> list[str]:
    """Put `path` first in the recent files; returns the new list."""
    path = str(Path(path).resolve())
    recent = [path] + [p for p in load_recent(s) if p != path]
    recent = recent[:MAX_RECENT]
    s.setValue("recent", recent)
    s.sync()
    return recent
