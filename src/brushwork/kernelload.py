"""Loading cached kernels without numba's registry refresh: the start-up of every stage.

Before its first cache load numba refreshes its whole typing and lowering registry: it
imports every numba extension (linear algebra, random numbers, typed containers, ...) and
installs their definitions, some 0.4 s of CPU at every start of every stage. A kernel that
comes from the cache needs none of that, only numba's runtime (NRT) and the symbols its
machine code calls; a kernel that has to be compiled still gets the refresh, from numba's
compiler itself. `lean_cache_loads()` makes cache loads take that short way. Of the
modules the refresh imports, only `numba.cpython.hashing` gives machine code a symbol (the
hash secret); it is imported when a cached kernel names it.

A cached kernel's entry holds its machine code and, for kernels compiled later that call
it, its LLVM bitcode. numba parses that bitcode at every load, only to list the symbols the
machine code defines (a third of a load's time); the cache loads here read those from the
machine code's own symbol table and parse the bitcode only when a compile links against it.

A loaded kernel's environments name the modules their code came from, numba's own among
them (`numba.np.arrayobj` for the arrays a kernel allocates, ...), and numba imports each
to hand its globals to the environment: `numba.np.arrayobj` alone costs some 50 ms. Only
object-mode code reads those globals (numba's pylowering); a nopython kernel reads only its
environment's constants. An environment with no constants of a numba module not imported
yet gets a dictionary with the module's name only.

numba also compiles its runtime's own LLVM module (reference counts, atomics) at every
start, some 25 ms; `_cached_runtime` keeps its machine code beside the kernels (in
$NUMBA_CACHE_DIR when set), keyed by numba's and llvmlite's versions and the CPU, and loads
it as a kernel is loaded.

As the stage's modules are imported, numba makes sure of its cache folder once for each
kernel (created, writable: a temporary file made and removed there); here once a folder.

`load_in_background(stage, order)` loads a stage's cached kernels in a thread of their own
while the stage reads its input: LLVM's linking runs without the interpreter's lock, and a
kernel loaded for the argument types it is called with is called without numba typing the
arguments in Python first.

numba's own import also imports scipy, only to check its version, yaml, only to read a
`.numba_config.yaml` where the command runs, and `importlib.metadata`, only to run the
entry points of numba extensions before a first compile; `quiet_numba_import()` imports
numba without the first two when they are not needed and with its entry-point module
standing in until that first compile (some 40 ms of CPU at every start in all).
"""

from __future__ import annotations

import os
import sys

HASH_SECRET = b"_numba_hashsecret_"


def quiet_numba_import() -> None:
    """Import numba for a process that runs one stage, hiding scipy (no brushwork kernel
    calls it) and, with no `.numba_config.yaml` here, yaml while it imports. Either stays
    importable afterwards, and one imported already is left as it is."""
    if "numba" in sys.modules:
        return
    hidden = [name for name in ("scipy", "yaml") if name not in sys.modules]
    if "yaml" in hidden and os.path.exists(".numba_config.yaml"):
        hidden.remove("yaml")
    for name in hidden:
        sys.modules[name] = None   # its import fails: numba goes on without it
    stub = None
    if "importlib.metadata" not in sys.modules:
        stub = _entry_points_stub()
        sys.modules.setdefault(ENTRY_POINTS, stub)
    try:
        import numba  # noqa: F401
    finally:
        for name in hidden:
            if name in sys.modules and sys.modules[name] is None:
                del sys.modules[name]
    core = sys.modules.get("numba.core")
    if stub is not None and core is not None and sys.modules.get(ENTRY_POINTS) is stub:
        core.entrypoints = stub   # `import numba.core.entrypoints` names it so


ENTRY_POINTS = "numba.core.entrypoints"


def _entry_points_stub():
    """Stands in for numba's entry-point module: its `init_all` imports the real one (and
    with it importlib.metadata) and runs it, as numba does before its first compile."""
    import threading
    import types

    stub = types.ModuleType(ENTRY_POINTS, "stands in for numba's until its first use")
    lock = threading.Lock()
    loaded = []

    def real():
        """The real module, imported once (threads that first compile at once wait for it
        to be complete; it is named in sys.modules only then)."""
        with lock:
            if not loaded:
                import importlib.machinery
                import importlib.util

                core = sys.modules["numba.core"]
                spec = importlib.machinery.PathFinder.find_spec(ENTRY_POINTS, core.__path__)
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
                loaded.append(module)
                if sys.modules.get(ENTRY_POINTS) is stub:
                    sys.modules[ENTRY_POINTS] = module
                    core.entrypoints = module
        return loaded[0]

    def attribute(name: str):
        if name.startswith("__"):   # the import system's and repr's questions
            raise AttributeError(name)
        return getattr(real(), name)

    stub.init_all = lambda: real().init_all()
    stub.__getattr__ = attribute
    return stub


def load_in_background(stage: str, order: tuple[str, ...]):
    """Start loading the cached kernels `order` names (in that order: the order the stage
    first calls them) of the table's rows for `stage`; returns the thread, to join once the
    stage is done, or None when there is nothing to load. A kernel not loaded here, or that
    fails to, is loaded or compiled at its first call as before."""
    import threading

    from brushwork.kernelcache import STALE, cached_kernels

    rank = {name: i for i, name in enumerate(order)}
    kernels = sorted(((d, sig) for d, sig in cached_kernels(stage, rank)
                      if d.py_func.__name__ in rank),
                     key=lambda k: rank[k[0].py_func.__name__])
    if not kernels:
        return None

    def load(todo) -> None:
        for disp, sig in todo:
            try:
                disp.compile(sig)
            except STALE:
                continue

    # the first here: the stage calls it soon, and a call that found it not loaded yet
    # would run numba's compile preamble (the extensions' entry points, Python typing)
    load(kernels[:1])
    kernels = kernels[1:]
    if not kernels:
        return None

    thread = threading.Thread(target=load, args=(kernels,), name="kernel loads", daemon=True)
    thread.start()
    return thread


def _mentions(obj, needle: bytes, depth: int = 3) -> bool:
    """Whether any bytes inside these nested tuples hold `needle`."""
    if isinstance(obj, (bytes, bytearray)):
        return needle in obj
    if depth and isinstance(obj, (tuple, list)):
        return any(_mentions(x, needle, depth - 1) for x in obj)
    return False


def elf_symbols(obj: bytes) -> set[str] | None:
    """The names of the symbols a 64-bit little-endian ELF relocatable object defines (all
    bindings, files and sections left out), or None when it is not such an object."""
    import struct

    try:
        if obj[:6] != b"\x7fELF\x02\x01":
            return None
        shoff, = struct.unpack_from("<Q", obj, 0x28)
        shentsize, shnum = struct.unpack_from("<HH", obj, 0x3A)
        sections = [struct.unpack_from("<IIQQQQIIQQ", obj, shoff + i * shentsize)
                    for i in range(shnum)]
        names: set[str] = set()
        for _, kind, _, _, offset, size, link, _, _, entsize in sections:
            if kind != 2 or entsize == 0:   # SHT_SYMTAB
                continue
            strings = sections[link][4]
            for k in range(size // entsize):
                name, info, _, shndx = struct.unpack_from("<IBBH", obj, offset + k * entsize)
                if name == 0 or shndx == 0 or (info & 15) in (3, 4):   # undefined, section, file
                    continue
                end = obj.index(b"\0", strings + name)
                names.add(obj[strings + name:end].decode())
        return names
    except (struct.error, ValueError, IndexError, UnicodeDecodeError):
        return None


def _lazy_bitcode(codegen) -> bool:
    """Make object-code cache entries load without parsing their bitcode (see above)."""
    import llvmlite.binding as ll

    lib_class = codegen.CPUCodeLibrary
    if getattr(lib_class._get_module_for_linking, "lean", False):
        return True
    if not all(hasattr(lib_class, n) for n in ("_unserialize", "_get_module_for_linking",
                                               "enable_object_caching",
                                               "_set_compiled_object",
                                               "_finalize_final_module")):
        return False
    numba_unserialize = lib_class._unserialize.__func__
    numba_linking = lib_class._get_module_for_linking

    def unserialize(cls, cg, state):
        name, kind, data = state
        names = elf_symbols(data[0]) if kind == "object" else None
        engine = getattr(cg, "_engine", None)
        if names is None or not hasattr(engine, "_defined_symbols"):
            return numba_unserialize(cls, cg, state)
        self = cg.create_library(name)
        self.enable_object_caching()
        self._set_compiled_object(data[0])
        self._brushwork_bitcode = data[1]
        self._finalize_final_module()
        engine._defined_symbols |= names
        return self

    def get_module_for_linking(self):
        bitcode = getattr(self, "_brushwork_bitcode", None)
        if bitcode is not None and self._shared_module is None:
            self._shared_module = ll.parse_bitcode(bitcode)
            self._brushwork_bitcode = None
        return numba_linking(self)

    get_module_for_linking.lean = True
    lib_class._unserialize = classmethod(unserialize)
    lib_class._get_module_for_linking = get_module_for_linking
    return True


def _light_environments(environment) -> bool:
    """Environments of numba modules not imported yet, with no constants, built without
    importing the module (see above)."""
    if getattr(environment._rebuild_env, "lean", False):
        return True
    if not all(hasattr(environment, n) for n in ("lookup_environment", "Environment")):
        return False
    numba_rebuild = environment._rebuild_env
    env_class = environment.Environment

    def rebuild_env(modname, consts, env_name):
        env = environment.lookup_environment(env_name)
        if env is not None:
            return env
        if consts or not str(modname).startswith("numba.") or modname in sys.modules:
            return numba_rebuild(modname, consts, env_name)
        env = env_class({"__name__": modname})
        env.env_name = env_name
        env_class._memo[env_name] = env
        return env

    rebuild_env.lean = True
    environment._rebuild_env = rebuild_env
    return True


def _runtime_cache_path(codegen) -> str | None:
    import hashlib

    import llvmlite
    import numba

    try:
        magic = repr(codegen.magic_tuple())
    except Exception:   # noqa: BLE001  (a codegen without one: numba compiles it)
        return None
    key = hashlib.sha256(f"{numba.__version__} {llvmlite.__version__} {magic}".encode())
    folder = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(os.path.dirname(__file__),
                                                               "__pycache__")
    return os.path.join(folder, f"numba-runtime-{key.hexdigest()[:16]}.bin")


def _cached_runtime(nrtdynmod) -> bool:
    """numba's runtime module from the machine code kept by an earlier start (see above)."""
    import pickle

    if getattr(nrtdynmod.compile_nrt_functions, "lean", False):
        return True
    if not hasattr(nrtdynmod, "create_nrt_module"):
        return False
    numba_compile = nrtdynmod.compile_nrt_functions

    def compile_nrt_functions(ctx):
        cg = ctx.codegen()
        path = _runtime_cache_path(cg)
        if path is None:
            return numba_compile(ctx)
        try:
            with open(path, "rb") as fh:
                state = pickle.load(fh)
            return cg._library_class._unserialize(cg, state)
        except Exception:   # noqa: BLE001  (absent or unreadable: compiled and kept anew)
            pass
        ir_mod, library = nrtdynmod.create_nrt_module(ctx)
        library.enable_object_caching()
        library.add_ir_module(ir_mod)
        library.finalize()
        try:
            data = pickle.dumps(library.serialize_using_object_code())
            tmp = f"{path}.{os.getpid()}"
            with open(tmp, "wb") as fh:
                fh.write(data)
            os.replace(tmp, path)
        except Exception:   # noqa: BLE001  (a read-only cache: compiled at every start)
            pass
        return library

    compile_nrt_functions.lean = True
    nrtdynmod.compile_nrt_functions = compile_nrt_functions
    return True


def _checked_folders_once(caching) -> None:
    """numba makes sure of its cache folder (created, writable: a temporary file made and
    removed there) for every kernel it is given, as the module that defines it is imported;
    a folder found writable once in this process is taken as such for its other kernels."""
    locator = getattr(caching, "_CacheLocator", None)
    if locator is None or getattr(locator.ensure_cache_path, "lean", False):
        return
    numba_ensure = locator.ensure_cache_path
    checked: set[str] = set()

    def ensure_cache_path(self):
        path = self.get_cache_path()
        if path not in checked:
            numba_ensure(self)
            checked.add(path)

    ensure_cache_path.lean = True
    locator.ensure_cache_path = ensure_cache_path


def _arrays_typed_without_masked(typeof) -> None:
    """numba types an array argument it has not seen the like of in Python, first asking
    whether it is a `numpy.ma.MaskedArray`, which imports numpy.ma (some 10 ms at every
    start). Until something else imports numpy.ma no masked array can exist, so the
    question is answered without it; numba's own function types them otherwise."""
    import numpy as np
    from numba.core import errors, types
    from numba.np.numpy_support import from_dtype, map_layout

    impl = getattr(typeof, "typeof_impl", None)
    if impl is None or not hasattr(impl, "dispatch"):
        return
    numba_ndarray = impl.dispatch(np.ndarray)
    if getattr(numba_ndarray, "lean", False):
        return

    def typeof_ndarray(val, c):
        if "numpy.ma" in sys.modules:
            return numba_ndarray(val, c)
        try:
            dtype = from_dtype(val.dtype)
        except errors.NumbaNotImplementedError:
            return numba_ndarray(val, c)   # its own error
        return types.Array(dtype, val.ndim, map_layout(val), readonly=not val.flags.writeable)

    typeof_ndarray.lean = True
    impl.register(np.ndarray)(typeof_ndarray)


def _magic_once(codegen) -> None:
    """numba keys every cache lookup by its codegen's "magic tuple" (target triple, CPU
    name, CPU features) and asks LLVM for the first two each time (a stage looks up some
    50 kernels); they do not change while the process lives, so each codegen asks once."""
    lib_class = getattr(codegen, "CPUCodegen", None)
    if lib_class is None or not hasattr(lib_class, "magic_tuple"):
        return
    if getattr(lib_class.magic_tuple, "lean", False):
        return
    numba_magic = lib_class.magic_tuple

    def magic_tuple(self):
        got = getattr(self, "_brushwork_magic", None)
        if got is None:
            got = numba_magic(self)
            self._brushwork_magic = got
        return got

    magic_tuple.lean = True
    lib_class.magic_tuple = magic_tuple


def lean_cache_loads() -> bool:
    """Make numba's cache loads skip the registry refresh (for the command line, whose
    process runs one stage). Returns False, leaving numba as it is, when its cache is not
    built the way this expects."""
    quiet_numba_import()
    from numba.core import caching, codegen, environment
    from numba.core.runtime import nrtdynmod, rtsys
    from numba.core.typing import typeof

    cache = caching.Cache
    if getattr(cache.load_overload, "lean", False):
        return True
    _lazy_bitcode(codegen)
    _light_environments(environment)
    _cached_runtime(nrtdynmod)
    _checked_folders_once(caching)
    _arrays_typed_without_masked(typeof)
    _magic_once(codegen)
    if not all(hasattr(cache, n) for n in ("_load_overload", "_index_key",
                                           "_guard_against_spurious_io_errors")):
        return False

    def load_overload(self, sig, target_context):
        if not self._enabled:
            return None
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            data = self._cache_file.load(self._index_key(sig, target_context.codegen()))
            if data is None:
                return None
            if _mentions(data, HASH_SECRET):
                import numba.cpython.hashing  # noqa: F401  (puts the secret's symbol in place)
            return self._impl.rebuild(target_context, data)
        return None  # an I/O error the guard swallowed: numba compiles instead

    load_overload.lean = True
    cache.load_overload = load_overload
    return True
