"""The project's build of its C (the compiled plant, the firmware core) with the system C compiler,
loaded through cffi: one way to build and load C here, cached, and one line saying what is missing.

A library is built with its strict flags into ``<build dir>/<hash>/`` (the hash covers the
compiler's version, the flags, the sources and the headers), into a temporary file then renamed,
so processes building at once never load a half-written one; the calls then go through a cffi
extension module compiled from the same sources where this Python can build one (API mode, about
0.1 us a call), else through the library dlopen'ed (ABI mode, about 1 us).
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path


class BuildError(RuntimeError):
    """The project's C (the plant, the firmware core) cannot be built or loaded here; the message is one
    line saying what is missing."""


def unavailable(load) -> str | None:
    """None when ``load()`` (a library's build-and-load) succeeds here, else the BuildError's one line: how
    every C library of the project says it cannot be used (then its Python counterpart runs, said so)."""
    try:
        load()
    except BuildError as exc:
        return str(exc)
    return None


def compiler() -> str:
    """The C compiler (``$CC`` or ``cc``); BuildError when there is none."""
    cc = os.environ.get("CC", "cc")
    path = shutil.which(cc)
    if path is None:
        raise BuildError(f"no C compiler: {cc!r} not found on PATH "
                         "(install one: apt-get install gcc)")
    return path


def cache_key(cc: str, sources, extra: tuple[str, ...], headers, flags) -> str:
    """A hash of the compiler's version, the flags, the sources and the headers: the cache's key."""
    h = hashlib.sha256()
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    except OSError as exc:
        raise BuildError(f"C compiler {cc}: {exc}") from None
    h.update(version.encode())
    h.update(" ".join(tuple(flags) + extra).encode())
    for p in tuple(sources) + tuple(headers):
        try:
            h.update(p.name.encode() + b"\0" + p.read_bytes())
        except OSError as exc:
            raise BuildError(f"{p}: {exc.strerror}") from None
    return h.hexdigest()[:16]


def compile_once(cc: str, out: Path, sources, extra: tuple[str, ...], includes, flags, what: str,
                 libs: tuple[str, ...] = ()) -> Path:
    """``out`` built from ``sources`` unless it exists (into a temporary file, then renamed: processes
    building at once never load a half-written one), linked with ``libs`` (after the sources, where a
    linker that drops unneeded libraries still sees them needed); BuildError with the compiler's first
    line."""
    if out.exists():
        return out
    try:   # a read-only checkout (a guest's 9p root, an install without write access) is a build error too
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=out.name + ".", suffix=".tmp")
    except OSError as exc:
        raise BuildError(f"{what}: cannot write the build into {out.parent}: {exc.strerror}") from None
    os.close(fd)
    cmd = [cc, *flags, *extra, *(f"-I{d}" for d in includes), *map(str, sources), *libs, "-o", tmp]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        Path(tmp).unlink(missing_ok=True)   # a linker that failed has removed its output already
        first = (r.stderr.strip() or r.stdout.strip()).splitlines()
        raise BuildError(f"{what}: the host build failed: {first[0] if first else r.returncode}")
    os.chmod(tmp, 0o755)   # loadable by every user (a service's own user flies a checkout root built)
    os.replace(tmp, out)
    return out


def _cdef(cc: str, headers, what: str) -> str:
    """The declarations of ``headers`` as cffi reads them: the #includes dropped, the rest
    preprocessed (macros expanded, comments gone), integer suffixes removed."""
    text = "".join(re.sub(r"(?m)^\s*#\s*include.*$", "", p.read_text()) + "\n" for p in headers)
    r = subprocess.run([cc, "-E", "-P", "-x", "c", "-"], input=text, capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"{what}: preprocessing the headers failed: {r.stderr.strip()[:200]}")
    return re.sub(r"\b(0x[0-9A-Fa-f]+|\d+)[uU]\b", r"\1", r.stdout)


def _cached_cdef(path: Path, headers, what: str) -> str:
    cache = path.with_name("cdef.h")
    if cache.exists():
        return cache.read_text()
    cdef = _cdef(compiler(), headers, what)
    fd, tmp = tempfile.mkstemp(dir=cache.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(cdef)
    # readable by every user, as the library beside it is: a checkout built by one user and flown by
    # another (a service's own user) reads the same cache
    os.chmod(tmp, 0o644)
    os.replace(tmp, cache)
    return cdef


def _load_api(cffi, cdef: str, key_dir: Path, api):
    """A library as a cffi extension module (API mode, built next to the strict build, once); None when
    this Python cannot build one (no Python.h, no setuptools): then the dlopen'ed library serves.
    ``api``: (module name, the C text that includes the headers, sources, include dirs, C flags), and
    optionally the libraries to link."""
    import importlib.machinery
    import importlib.util
    import sysconfig
    module, includes_text, sources, include_dirs, cflags = api[:5]
    libs = api[5] if len(api) > 5 else ()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    target = key_dir / (module + suffix)
    if not target.exists():
        if not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
            return None
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(module, includes_text, sources=[str(p) for p in sources],
                       include_dirs=[str(d) for d in include_dirs], extra_compile_args=list(cflags),
                       extra_link_args=list(libs))
        try:
            with tempfile.TemporaryDirectory(dir=key_dir) as tmp:
                import contextlib
                import io
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    built = ffi.compile(tmpdir=tmp, verbose=False)
                os.replace(built, target)
        except Exception:   # noqa: BLE001 -- any failure of the optional fast path leaves the ABI one
            return None
    spec = importlib.util.spec_from_file_location(module, target)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ffi, mod.lib


def load_library(what: str, build_dir: Path, lib_name: str, sources, cdef_headers, headers, includes,
                 flags, api, libs: tuple[str, ...] = ()) -> tuple:
    """``(ffi, lib, mode)``: one of the project's C libraries through cffi, built if needed.

    The library is always built first with the strict flags ``flags`` (the gate every source passes),
    cached under ``build_dir/<hash of sources, headers, flags, compiler>/``; the calls then go through
    a cffi extension module compiled from the same sources where this Python can build one (``api``:
    see ``_load_api``; mode "api"), else through that library dlopen'ed (mode "abi").  ``what`` names
    the library in the one line of a BuildError; ``libs`` are linked after the sources."""
    try:
        import cffi
    except ImportError:
        raise BuildError(f"{what}: needs cffi (pip install cffi; it is in pyproject.toml's dependencies)") from None
    cc = compiler()
    extra = ("-fPIC", "-shared")
    # the key covers the API module's flags too: it is built into the same directory
    key = cache_key(cc, sources, extra + tuple(api[4]) + tuple(libs), headers, flags)
    path = compile_once(cc, build_dir / key / lib_name, sources, extra, includes, flags, what, libs)
    try:   # a cache another user built and this one cannot read (or write into): a build error, said
        cdef = _cached_cdef(path, cdef_headers, what)
        got = _load_api(cffi, cdef, path.parent, api)
    except (OSError, ImportError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).splitlines()[0]
        raise BuildError(f"{what}: cannot use the build in {path.parent}: {why}") from None
    if got is not None:
        return got[0], got[1], "api"
    ffi = cffi.FFI()
    try:
        ffi.cdef(cdef)
        lib = ffi.dlopen(str(path))
    except (cffi.CDefError, OSError) as exc:
        raise BuildError(f"{what}: cannot load {path}: {str(exc).splitlines()[0]}") from None
    return ffi, lib, "abi"
