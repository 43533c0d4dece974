"""Optional numba-compiled modules: built ahead of time once per source version, else jitted.

A ``CompiledModule`` names plain-Python functions written for numba (loops over arrays and
floats) and the signatures to export. The first use compiles them into an extension module
(numba's pycc, pending deprecation since numba 0.57, so the ``fast`` extra pins numba's range;
it needs a C compiler) in a cache folder keyed by the sources and numpy's version; later
processes import that module without importing numba (whose own start-up costs 0.5-0.7 s and
tens of MB of memory, which an onboard agent should not pay). Where pycc or the compiler is
missing, numba compiles the same functions just in time, cached on disk.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np

log = logging.getLogger(__name__)


def numba_installed() -> bool:
    try:
        return importlib.util.find_spec("numba") is not None
    except ValueError:  # sys.modules["numba"] = None: imports of it are blocked
        return False


def cache_root() -> Path:
    """$SWARM_NUMBA_CACHE, else the user's cache folder (~/.cache/swarm/numba)."""
    return Path(os.environ.get("SWARM_NUMBA_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "swarm", "numba"))


@contextlib.contextmanager
def _build_lock(folder: Path):
    """One builder at a time per cache folder (campaign workers and agents start together)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "build.lock", "w") as fh:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock, the rename below is still atomic
            yield
            return
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class CompiledModule:
    """Functions ``exports`` (name -> (function, pycc signature)) compiled together; ``helpers``
    are the plain functions they call (made callable from compiled code), those also in
    ``inline`` inlined into their callers by numba (a call passing many arrays costs their
    reference counts: 130 ns of a 150 ns track update); ``sources`` the files whose text
    keys the build."""

    def __init__(self, stem: str, exports: dict[str, tuple[Callable, str]],
                 helpers: tuple[Callable, ...], sources: tuple[str, ...],
                 inline: tuple[Callable, ...] = ()) -> None:
        self.stem, self.exports, self.helpers, self.sources = stem, exports, helpers, sources
        self.inline = inline
        self._loaded: SimpleNamespace | ModuleType | None = None

    @functools.cached_property
    def key(self) -> str:
        h = hashlib.sha256()
        for path in (*self.sources, __file__):
            h.update(Path(path).read_bytes())
        h.update(np.__version__.encode())
        return h.hexdigest()[:16]

    def cache_dir(self) -> Path:
        return cache_root() / self.key

    @property
    def module_name(self) -> str:
        return f"_swarm_{self.stem}_{self.key}"

    def built_file(self) -> Path:
        return self.cache_dir() / (self.module_name + importlib.machinery.EXTENSION_SUFFIXES[0])

    def available(self) -> bool:
        """True when it can run: built already, or numba is installed to build it."""
        return self.built_file().exists() or numba_installed()

    def needs_build(self) -> bool:
        """True when the first use here will compile (nothing built for these sources yet)."""
        return not self.built_file().exists()

    def _register(self) -> None:
        from numba.extending import register_jitable

        for f in self.helpers:
            register_jitable(inline="always" if f in self.inline else "never")(f)

    def build(self) -> Path:
        """Compile the ahead-of-time module into ``cache_dir()`` unless it is there; its path."""
        target = self.built_file()
        with _build_lock(target.parent):
            if target.exists():
                return target
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # pycc's pending deprecation
                from numba.pycc import CC
            self._register()
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                cc = CC(self.module_name)
                cc.output_dir = tmp
                cc.verbose = False
                for name, (func, sig) in self.exports.items():
                    cc.export(name, sig)(func)
                cc.compile()
                os.replace(Path(tmp) / target.name, target)
        return target

    def jit(self) -> SimpleNamespace:
        """The same functions compiled just in time, cached on disk beside the module's place."""
        import numba

        self._register()
        previous = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = str(self.cache_dir() / "jit")  # read when caching is enabled
        try:  # compiled now, for the exported types, not at a first call inside a loop
            return SimpleNamespace(**{n: numba.njit(sig, cache=True, nogil=True)(f)
                                      for n, (f, sig) in self.exports.items()})
        finally:
            numba.config.CACHE_DIR = previous

    def load(self) -> SimpleNamespace | ModuleType:
        """The built module (building it on first use), else its functions jitted. Raises
        RuntimeError when neither is possible (no module built and numba not installed)."""
        if self._loaded is not None:
            return self._loaded
        path = self.built_file()
        if not path.exists():
            if not numba_installed():
                raise RuntimeError(f"the compiled {self.stem} kernels need numba: "
                                   "pip install 'swarm-enclose[fast]'")
            log.info("compiling the %s kernels into %s (once)", self.stem, path.parent)
            try:
                path = self.build()
            except Exception as exc:  # no C compiler, or a numba without pycc
                log.warning("ahead-of-time build failed (%s); compiling just in time instead",
                            exc)
                self._loaded = self.jit()
                return self._loaded
        spec = importlib.util.spec_from_file_location(self.module_name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        self._loaded = mod
        return mod
