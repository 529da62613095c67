"""Compile CasADi Functions to C once, cache the shared library on disk.

:func:`compiled` generates C for a Function, names the library after a hash of
that C (and the compiler flags and CasADi version), builds it with gcc only if
no library of that name is cached, and loads it with ``casadi.external``. A
change to the model therefore changes the hash and compiles anew; an unchanged
model reuses the library across runs and processes.

The cache folder is ``$KBCTRL_CACHE`` or ``~/.cache/kbctrl``. Set
``KBCTRL_NO_COMPILE=1`` to use CasADi's virtual machine instead (slower, same
numbers). If no C compiler is found the VM is used and a warning says so.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

CFLAGS = ("-O2", "-fPIC", "-shared")

# Seconds spent compiling in this process, per Function name (for benchmarks).
compile_seconds: dict[str, float] = {}


def cache_dir() -> Path:
    path = Path(os.environ.get("KBCTRL_CACHE", Path.home() / ".cache" / "kbctrl"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def compiled(fn: ca.Function) -> ca.Function:
    """The same Function, evaluated from cached compiled C where possible."""
    lib = _library(fn)
    return fn if lib is None else ca.external(fn.name(), str(lib))


def _library(fn: ca.Function) -> Path | None:
    """Path of the cached shared library for ``fn`` (built if missing), or None for the VM."""
    if os.environ.get("KBCTRL_NO_COMPILE"):
        return None
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        c_file = f"{name}.c"
        gen = ca.CodeGenerator(c_file, {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, c_file).read_bytes()
    return shared_library(name, source, ["-lm"])


def shared_library(name: str, source: bytes, args: list[str]) -> Path | None:
    """C ``source`` built with gcc (``CFLAGS`` then ``args``: include paths, libraries) into the cache.

    The library is named after a hash of the source, the flags and CasADi's version, and
    built only if missing; None (with a warning) when there is no compiler or the build fails.
    """
    cc = _compiler()
    if cc is None:
        warnings.warn(f"kbctrl: no C compiler found for {name}; using the slower fallback", stacklevel=3)
        return None
    digest = hashlib.sha256(source + " ".join([*CFLAGS, *args]).encode()
                            + ca.CasadiMeta.version().encode()).hexdigest()[:16]
    lib = cache_dir() / f"{name}_{digest}.so"
    if lib.exists():
        return lib
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp, f"{name}.c")
        c_file.write_bytes(source)
        t0 = time.perf_counter()
        partial = Path(tmp, lib.name)
        proc = subprocess.run([cc, *CFLAGS, "-o", str(partial), str(c_file), *args], capture_output=True, text=True)
        if proc.returncode != 0:
            warnings.warn(f"kbctrl: compiling {name} failed ({proc.stderr.strip()[:200]}); using the slower fallback",
                          stacklevel=3)
            return None
        # Move into place atomically, so parallel workers never load half a file.
        staged = lib.with_name(f".{lib.name}.{os.getpid()}")
        shutil.copyfile(partial, staged)
        os.replace(staged, lib)
        compile_seconds[name] = time.perf_counter() - t0
    return lib


class Native:
    """Call a dense CasADi Function with numpy arrays and no copies.

    Uses the compiled C through ctypes when a compiler is available (the hot
    paths: the simulator's chunks of RK4 steps), else the Function itself.
    Inputs must be float64 arrays in column-major order of the Function's
    input shapes; outputs are written into column-major arrays.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{fn.name()}: input {i} is not dense")
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(f"{fn.name()}: output {i} is not dense (use casadi.densify)")
        self.shapes_out = [fn.size_out(i) for i in range(fn.n_out())]
        lib_path = _library(fn)
        self._c = None
        if lib_path is not None:
            lib = ctypes.CDLL(str(lib_path))
            c_int = ctypes.c_longlong
            sz = [c_int() for _ in range(4)]
            getattr(lib, fn.name() + "_work")(*[ctypes.byref(x) for x in sz])
            self._arg = (ctypes.c_void_p * max(sz[0].value, fn.n_in()))()
            self._res = (ctypes.c_void_p * max(sz[1].value, fn.n_out()))()
            self._iw = np.zeros(max(sz[2].value, 1), dtype=np.int64)
            self._w = np.zeros(max(sz[3].value, 1))
            self._c = getattr(lib, fn.name())
            self._c.restype = ctypes.c_int
            self._lib = lib

    def bound(self) -> BoundNative:
        """A caller of this Function that keeps its buffers: see :class:`BoundNative`."""
        return BoundNative(self)

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        outs = [np.empty(shape, order="F") for shape in self.shapes_out]
        if self._c is None:
            res = self.fn(*args)
            res = res if isinstance(res, (list, tuple)) else [res]
            for o, r in zip(outs, res):
                o[...] = np.asarray(r).reshape(o.shape, order="F")
            return outs
        keep = [np.asarray(a, dtype=float, order="F") for a in args]
        for i, a in enumerate(keep):
            self._arg[i] = a.ctypes.data
        for i, o in enumerate(outs):
            self._res[i] = o.ctypes.data
        status = self._c(self._arg, self._res, self._iw.ctypes.data_as(ctypes.c_void_p),
                         self._w.ctypes.data_as(ctypes.c_void_p), 0)
        if status != 0:
            raise RuntimeError(f"{self.fn.name()}: evaluation failed (status {status})")
        return outs


class BoundNative:
    """A :class:`Native` call whose input and output buffers are allocated once, with their
    pointers handed to the compiled C once: each call copies the arguments into the input
    buffers and returns the *same* output arrays, overwritten (copy what must outlive the
    next call). For a Function called every sample, where building the pointer table
    per call cost as much as the evaluation (54 against 31 microseconds for the MPC's QP).
    """

    def __init__(self, native: Native):
        self.native = native
        fn = native.fn
        self._ins = [np.zeros(fn.size_in(i), order="F") for i in range(fn.n_in())]
        self.outs = [np.zeros(shape, order="F") for shape in native.shapes_out]
        self._flat = [a.reshape(-1, order="F") for a in self._ins]
        self._call = None
        if native._c is not None:
            arg = (ctypes.c_void_p * len(native._arg))()
            res = (ctypes.c_void_p * len(native._res))()
            for i, a in enumerate(self._ins):
                arg[i] = a.ctypes.data
            for i, o in enumerate(self.outs):
                res[i] = o.ctypes.data
            iw = np.zeros_like(native._iw)
            w = np.zeros_like(native._w)
            self._keep = (arg, res, iw, w)
            c_fn, p_iw, p_w = native._c, iw.ctypes.data_as(ctypes.c_void_p), w.ctypes.data_as(ctypes.c_void_p)
            self._call = lambda: c_fn(arg, res, p_iw, p_w, 0)

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        if self._call is None:
            for o, r in zip(self.outs, self.native(*args)):
                o[...] = r
            return self.outs
        for buf, a in zip(self._flat, args):
            # Column-major order, as the C reads it (a 1-D or column argument is that already).
            np.copyto(buf, a.reshape(-1, order="F") if a.ndim > 1 else a)
        status = self._call()
        if status != 0:
            raise RuntimeError(f"{self.native.fn.name()}: evaluation failed (status {status})")
        return self.outs
