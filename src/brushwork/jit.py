"""numba's `njit`, with a cache stamp that follows a kernel into the modules it calls.

numba keeps a compiled kernel on disk under a stamp of its own source file only (checked
when the cache's index is read). But a kernel's machine code holds the helpers it calls
from other modules (light's kernels inline raytrace's `first_hit`, bsp's call winding's
`split_winding`) and the numbers it reads from them, frozen as constants: with numba's
stamp, an edit to a helper's module alone would leave the callers' stale code in use.

Every brushwork kernel module takes `njit` from here, and its kernels' stamp covers their
own file and, through the module's import statements, each brushwork module it takes
something from that is a kernel module too (it takes `njit` from here) or that it takes
upper-case names (constants) or a module as a whole from; and so on from those modules.
The stamp holds the files' contents (a hash), so an installed package keeps its stamps
from run to run, and a module with none of these imports keeps numba's own stamp.

The imports are read without running or parsing a module (light's kernels alone take some
35 ms to parse, at every start): only the statements that start a line, `from ... import`
and `import`, are read, and only those that name brushwork or a relative module.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re

import numba

PACKAGE = os.path.dirname(os.path.abspath(__file__))
NAME = "brushwork"

# where an import statement starts a line (a search this plain takes a twelfth of the time
# of one that matches the whole statement)
_IMPORT = re.compile(rb"\n(?:from|import)[ \t]")


def njit(*args, **options):
    """`numba.njit`, as a decorator with or without options; a kernel made with
    `cache=True` carries the stamp of its module's helpers (see above)."""
    if args and callable(args[0]) and not isinstance(args[0], str):
        return _stamped(numba.njit(*args, **options))
    decorate = numba.njit(*args, **options)
    return lambda func: _stamped(decorate(func))


def _stamped(made):
    """The kernel with its cache's stamp widened (a plain function, under numba's
    DISABLE_JIT, or a kernel with no cache is left as it is)."""
    cache_file = getattr(getattr(made, "_cache", None), "_cache_file", None)
    func = getattr(made, "py_func", None)
    if cache_file is None or func is None or not hasattr(cache_file, "_source_stamp"):
        return made
    helpers = _helpers_stamp(func.__code__.co_filename)
    if helpers:
        cache_file._source_stamp = (cache_file._source_stamp, helpers)
    return made


@functools.cache
def _helpers_stamp(path: str) -> tuple[tuple[str, str], ...]:
    """(name, hash) of each file `helper_files` names: once a module, for all its kernels
    (a module's helpers are imported before it, and a process reads each file once)."""
    return tuple((_relative(p), hashlib.sha256(_read(p)).hexdigest())
                 for p in helper_files(path))


def helper_files(path: str) -> tuple[str, ...]:
    """The brushwork source files a kernel module's stamp covers besides its own (sorted)."""
    path = os.path.abspath(path)
    seen = {path}
    todo = [path]
    while todo:
        for dep in _counted(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    seen.discard(path)
    return tuple(sorted(seen))


def _counted(path: str) -> list[str]:
    """The files of the brushwork modules this one takes kernels, constants or a module
    from (its direct imports only)."""
    return [file for file, names in _imports(path)
            if names is None   # the module as a whole
            or any(n.isupper() for n in names) or _is_kernel_module(file)]


@functools.cache
def _is_kernel_module(path: str) -> bool:
    """Whether the module takes `njit` from here (its imports read only if it names it)."""
    return b"njit" in _read(path) and any(file == _JIT and names and "njit" in names
                                          for file, names in _imports(path))


@functools.cache
def _read(path: str) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError:
        return b""


@functools.cache
def _imports(path: str) -> tuple:
    """(file, names taken) of each brushwork module the file imports at the start of a
    line (names None where it takes the module itself)."""
    data = _read(path)
    package = _package_of(path)
    starts = [m.start() + 1 for m in _IMPORT.finditer(data)]
    if data.startswith((b"from ", b"import ")):
        starts.insert(0, 0)
    out = []
    for start in starts:
        end = data.find(b"\n", start)
        end = len(data) if end < 0 else end
        if b"(" in data[start:end]:   # a parenthesised list: to its closing bracket
            end = data.find(b")", start) + 1 or len(data)
        statement = data[start:end]
        if b"brushwork" in statement or statement.startswith(b"from ."):   # not numpy's
            out += _taken(statement.decode("utf-8", "replace"), package)
    return tuple(out)


def _taken(statement: str, package: str | None) -> list[tuple[str, tuple[str, ...] | None]]:
    """(file, names) of one import statement's brushwork modules."""
    words = " ".join(line.split("#", 1)[0] for line in statement.split("\n"))
    words = words.replace("(", " ").replace(")", " ").replace("\\", " ")
    if words.startswith("import "):
        return [(file, None) for part in words[7:].split(",") if part.split()
                if (file := _module_file(part.split()[0]))]
    module, sep, names = words[5:].partition(" import ")
    module = module.strip()
    level = len(module) - len(module.lstrip("."))
    base = _absolute(module[level:] or None, level, package)
    file = _module_file(base) if sep and base else None
    if file is None:
        return []
    out: list[tuple[str, tuple[str, ...] | None]] = []
    taken = []
    for part in names.split(","):
        if not part.split():
            continue
        name = part.split()[0]
        # only a package's names can be modules
        sub = _module_file(f"{base}.{name}") if file.endswith("__init__.py") else None
        if sub:
            out.append((sub, None))
        else:
            taken.append(name)
    if taken:
        out.append((file, tuple(taken)))
    return out


def _package_of(path: str) -> str | None:
    """The dotted name of the package a brushwork file is in."""
    folder = os.path.dirname(path)
    if folder == PACKAGE:
        return NAME
    if not folder.startswith(PACKAGE + os.sep):
        return None
    return NAME + folder[len(PACKAGE):].replace(os.sep, ".")


def _absolute(module: str | None, level: int, package: str | None) -> str | None:
    """The dotted name a relative import names."""
    if not level:
        return module
    if package is None:
        return None
    parts = package.split(".")
    if level - 1 >= len(parts):
        return None
    base = ".".join(parts[:len(parts) - (level - 1)])
    return f"{base}.{module}" if module else base


@functools.cache
def _module_file(module: str) -> str | None:
    """The source file of a brushwork module (None: not brushwork's, or not a module)."""
    parts = module.split(".")
    if parts[0] != NAME:
        return None
    base = os.path.join(PACKAGE, *parts[1:])
    for file in (base + ".py", os.path.join(base, "__init__.py")):
        if os.path.isfile(file):
            return file
    return None


_JIT = os.path.join(PACKAGE, "jit.py")


def _relative(path: str) -> str:
    return path[len(PACKAGE) + 1:].replace(os.sep, "/")
