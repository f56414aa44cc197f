"""Compiling CasADi functions to C: now for mid-sized problems, in the background for large ones.

CasADi's virtual machine interprets an SX function at a few ns per instruction; the same
function compiled by gcc runs 5-8x faster (the two-car racing game's Jacobian: 81 us vs
650 us). Compiling costs ~0.25 ms per instruction at ``-O1``, so :func:`jit_mode` compiles
problems of up to :data:`JIT_INSTRUCTIONS` at once (:func:`compile_functions`, a few
seconds), larger ones up to :data:`JIT_BACKGROUND_MAX` in a detached process
(:class:`BackgroundCompile`, at ``-O2``, ~65 s for the racing game) while the caller keeps
using the virtual machine. Libraries are cached in :data:`CACHE_DIR` under a hash of the serialized
functions, so each problem compiles once per user and machine.

A cached library is code this process runs, so the cache is guarded (:func:`safe_cache`):
it is per user by default (``GNE_RACING_CACHE``, else ``$XDG_CACHE_HOME/gne-racing``, else
``~/.cache/gne-racing``), created with mode 0700, and refused -- one line on stderr, then
CasADi's virtual machine for background compiles, a private temporary directory for
immediate ones -- when another user owns it or others may write to it. Every library's
SHA-256 is recorded beside it (``<library>.sha256``) when it is built and checked before
``ca.external`` loads it (:func:`load_library`): a library that does not match (truncated by a
full disk, damaged, replaced) or does not load is deleted and rebuilt, never loaded.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca


def default_cache_dir() -> Path:
    """``GNE_RACING_CACHE`` if set, else ``$XDG_CACHE_HOME/gne-racing`` (an absolute
    ``XDG_CACHE_HOME``, as the XDG spec requires), else ``~/.cache/gne-racing``."""
    if os.environ.get("GNE_RACING_CACHE"):
        return Path(os.environ["GNE_RACING_CACHE"])
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / "gne-racing"


#: Where compiled CasADi functions are cached (:func:`default_cache_dir`).
CACHE_DIR = default_cache_dir()
_REFUSED: set[Path] = set()


def cache_problem(path: Path) -> str | None:
    """Why ``path`` is not a safe cache, or ``None``: it is created (mode 0700) if missing, and
    must then be a directory owned by this user that nobody else may write to."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.stat()
    except OSError as exc:
        return f"it cannot be created ({exc.strerror or exc})"
    if st.st_uid != os.getuid():
        return f"it is owned by uid {st.st_uid}, not by you (uid {os.getuid()})"
    if st.st_mode & 0o022:
        return f"others may write to it (mode {st.st_mode & 0o777:o})"
    return None


def _warn(message: str) -> None:
    print(f"gne-racing: warning: {message}", file=sys.stderr)


def safe_cache() -> Path | None:
    """:data:`CACHE_DIR` if it is safe (:func:`cache_problem`), else ``None`` after a one-line
    warning on stderr (once per directory and process)."""
    problem = cache_problem(CACHE_DIR)
    if problem is None:
        return CACHE_DIR
    if CACHE_DIR not in _REFUSED:
        _REFUSED.add(CACHE_DIR)
        _warn(f"not using the compile cache {CACHE_DIR}: {problem}; compiling privately or using CasADi's "
              f"virtual machine (set GNE_RACING_CACHE to a directory only you can write)")
    return None


def digest_path(lib: Path) -> Path:
    """Where the SHA-256 of ``lib`` recorded at build time lives."""
    return lib.with_suffix(".sha256")


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: Records ``sha256(argv[1])`` in ``argv[2]`` (used by the detached compile's shell script).
_DIGEST_SCRIPT = ("import hashlib, sys; d = hashlib.sha256(open(sys.argv[1], 'rb').read()).hexdigest(); "
                  "open(sys.argv[2], 'w').write(d)")


def load_library(lib: Path, names: list[str]) -> list[ca.Function] | None:
    """The functions ``names`` of ``lib`` via ``ca.external`` if its bytes match the digest
    recorded when it was built; ``None`` if there is no library. A library without a recorded
    digest, with a different one, or that fails to load is deleted (with a one-line warning)
    so that it gets rebuilt, and ``None`` is returned."""
    try:
        recorded = digest_path(lib).read_text().strip()
        matches = file_digest(lib) == recorded
    except FileNotFoundError:
        if not lib.exists():
            return None
        matches = False
    if matches:
        try:
            return [ca.external(n, str(lib)) for n in names]
        except RuntimeError as exc:
            problem = f"it does not load ({str(exc).strip().splitlines()[-1][:200]})"
    else:
        problem = "it does not match the digest recorded when it was built"
    _warn(f"cached library {lib} deleted, to be rebuilt: {problem}")
    for path in (lib, digest_path(lib)):
        with contextlib.suppress(OSError):
            path.unlink()
    return None


def compiler_available() -> bool:
    """Whether a C compiler for :func:`compile_functions` is on ``PATH``."""
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def library_path(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",),
                 directory: Path | None = None, extra_source: str = "") -> Path:
    """Where the compiled ``functions`` live in ``directory`` (default :data:`CACHE_DIR`): keyed
    by a hash of their serialized expression graphs, the compiler flags, the CasADi version and
    any hand-written C appended to their code (``extra_source``)."""
    digest = hashlib.sha256(" ".join((ca.__version__, *flags)).encode())
    for f in functions:
        digest.update(f.serialize().encode())
    digest.update(extra_source.encode())
    return (CACHE_DIR if directory is None else directory) / f"{name}_{digest.hexdigest()[:20]}.so"


def _write_source(functions: list[ca.Function], lib: Path, extra_source: str = "") -> Path:
    """C source of ``functions`` (common subexpressions eliminated first: ~10% fewer
    operations on the racing game), then ``extra_source``, next to ``lib``; returns its path."""
    cg = ca.CodeGenerator(f"{lib.stem}.c", {"with_header": False})
    for f in functions:
        if f.is_a("SXFunction"):
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            f = ca.Function(f.name(), ins, [ca.cse(out) for out in f.call(ins)], f.name_in(), f.name_out())
        cg.add(f)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        cg.generate(tmp + os.sep)
        source = lib.with_suffix(f".{os.getpid()}.c")
        os.replace(Path(tmp, f"{lib.stem}.c"), source)
    if extra_source:
        with open(source, "a") as f:
            f.write("\n" + extra_source)
    return source


def _compile_command(source: Path, lib: Path, flags: tuple[str, ...]) -> tuple[list[str], Path]:
    """The compiler call building ``source`` into a partial file, and that file (renamed to
    ``lib`` when complete, so a library in the cache is always whole)."""
    partial = lib.with_suffix(f".{os.getpid()}.tmp")
    return [os.environ.get("CC", "gcc"), *flags, "-shared", "-fPIC", str(source), "-o", str(partial), "-lm"], partial


def compile_functions(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)) -> list[ca.Function]:
    """The same functions compiled to C and loaded with ``ca.external`` (waits for the compiler).

    The shared library is cached at :func:`library_path` with its digest, so the same problem
    compiles once per user and machine; with no safe cache (:func:`safe_cache`) it is built in
    a private temporary directory, loaded and deleted. Raises ``RuntimeError`` when compiling
    or loading fails.
    """
    names = [f.name() for f in functions]
    cache = safe_cache()
    if cache is None:
        with tempfile.TemporaryDirectory(prefix="gne-racing-") as private:
            lib = library_path(functions, name, flags, Path(private))
            _build(functions, name, flags, lib)
            return _load_built(lib, names)
    lib = library_path(functions, name, flags, cache)
    loaded = load_library(lib, names)
    if loaded is None:
        _build(functions, name, flags, lib)
        loaded = _load_built(lib, names)
    return loaded


def cached_library(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",),
                   extra_source: str = "") -> Path | None:
    """The path of ``functions`` (with ``extra_source``) compiled into the cache, built now if it
    is not there (waits for the compiler), for a caller that loads it itself (e.g. ``ctypes``);
    ``None`` without a safe cache (:func:`safe_cache`). Raises ``RuntimeError`` when compiling
    or loading fails."""
    cache = safe_cache()
    if cache is None:
        return None
    lib = library_path(functions, name, flags, cache, extra_source)
    names = [f.name() for f in functions]
    if load_library(lib, names) is None:
        _build(functions, name, flags, lib, extra_source)
        _load_built(lib, names)
    return lib


def _build(functions, name, flags, lib: Path, extra_source: str = "") -> None:
    """Compile ``functions`` (and ``extra_source``) into ``lib``, its digest recorded first (so a
    library in place always has one)."""
    source = _write_source(functions, lib, extra_source)
    cmd, partial = _compile_command(source, lib, flags)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {name} failed: {proc.stderr.strip()[:500]}")
        digest_path(lib).write_text(file_digest(partial))
        os.replace(partial, lib)
    finally:
        source.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)


def _load_built(lib: Path, names: list[str]) -> list[ca.Function]:
    loaded = load_library(lib, names)
    if loaded is None:
        raise RuntimeError(f"the library just compiled, {lib}, does not load")
    return loaded


#: Compiler flags of the background libraries: the large hot paths of long runs. ``-O2`` solves the
#: recorded warm solves of the two-car racing game 5-15% faster than ``-O1`` (bitwise the same
#: solutions; ``benchmarks/warm_solve_replay.py``) for ~1.6x its compile time and ~15% more memory.
BACKGROUND_FLAGS = ("-O2",)


class BackgroundCompile:
    """Compiles ``functions`` to :func:`library_path` in a detached process (it finishes even
    if this one exits; ``flock`` makes the machine's background compiles take turns).

    :meth:`poll` returns the compiled functions once the library exists and matches its
    digest (else ``None``); :attr:`failed` says the compile failed (``<library>.failed``; the
    compiler's output is kept in ``<library>.log``), was killed, could not start (e.g. an
    unwritable cache), the cache is refused (:func:`safe_cache`), or the library it made did
    not verify or load (deleted: the next process rebuilds it).
    Several processes asking for the same library start one compile between them: the
    first leaves a ``<library>.building`` marker, the others wait for the library.
    """

    #: A marker older than this (s) is left over from a killed compile and is ignored.
    STALE_MARKER = 1800.0

    def __init__(self, functions: list[ca.Function], name: str, flags: tuple[str, ...] = BACKGROUND_FLAGS,
                 extra_source: str = ""):
        self.names = [f.name() for f in functions]
        self.extra_source = extra_source  # hand-written C appended to the functions' code
        cache = safe_cache()
        self.lib = library_path(functions, name, flags, cache, extra_source)
        self.marker, self.log = self.lib.with_suffix(".building"), self.lib.with_suffix(".log")
        self.failed_marker = self.lib.with_suffix(".failed")
        self._unusable, self._ready = cache is None, None
        if self._unusable:
            return
        self._ready = load_library(self.lib, self.names)  # a damaged library is deleted here
        if not (self._ready or self.failed_marker.exists() or self._building_elsewhere()):
            try:
                self._start(functions, flags)
            except OSError:  # no cache to write to: nothing runs, so `failed` holds
                with contextlib.suppress(OSError):
                    self.marker.unlink()

    def _start(self, functions: list[ca.Function], flags: tuple[str, ...]) -> None:
        source = _write_source(functions, self.lib, self.extra_source)
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # another process won the race to start it
            source.unlink(missing_ok=True)
            return
        os.close(fd)
        cmd, partial = _compile_command(source, self.lib, flags)
        q = " ".join(map(shlex.quote, cmd))
        partial, lib, marker, failed, log = (shlex.quote(str(p)) for p in (partial, self.lib, self.marker,
                                                                            self.failed_marker, self.log))
        digest = shlex.quote(str(digest_path(self.lib)))
        record = " ".join(map(shlex.quote, (sys.executable, "-c", _DIGEST_SCRIPT))) + f" {partial} {digest}"
        script = (f"if {q} && {record}; then mv -f {partial} {lib}; rm -f {log}; else touch {failed}; fi; "
                  f"rm -f {partial} {marker} {shlex.quote(str(source))}")
        lock = shutil.which("flock")
        argv = [lock, str(self.lib.parent / "compile.lock"), "sh", "-c", script] if lock else ["sh", "-c", script]
        with open(self.log, "w") as log:
            subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True)

    def _building_elsewhere(self) -> bool:
        try:
            return time.time() - self.marker.stat().st_mtime < self.STALE_MARKER
        except OSError:
            return False

    @property
    def failed(self) -> bool:
        return self._unusable or self.failed_marker.exists() or not (self.lib.exists() or self._building_elsewhere())

    def poll(self) -> list[ca.Function] | None:
        """The compiled functions if the library is ready and verified, else ``None``."""
        if self._ready is None and not self._unusable:
            self._ready = load_library(self.lib, self.names)  # a bad one is deleted: `failed` then holds
        return self._ready


#: ``jit=None`` compiles ``F`` and ``dF/dz`` right away when together they have this many CasADi
#: instructions (lower, upper): below, compiling saves microseconds per solve for a gcc start;
#: above, the one-time compile grows past a few seconds (~0.25 ms per instruction at ``-O1``).
JIT_INSTRUCTIONS = (2_000, 25_000)
#: Up to this many instructions ``jit=None`` compiles in the background instead (the two-car
#: racing game, ~140k: ~1 min at -O2 once per machine, then an 8x faster Jacobian; the
#: three- and four-car games, ~230k and ~330k, so that N-car closed loops run compiled too).
JIT_BACKGROUND_MAX = 400_000
#: ``GNE_RACING_JIT``: ``auto`` (default, the policy above), ``small`` (never in the
#: background: large problems stay in CasADi's virtual machine) or ``off`` (never compile).
JIT_MODES = ("auto", "small", "off")


def jit_mode(functions: list[ca.Function]) -> str | None:
    """How ``jit=None`` treats ``functions``: ``"now"``, ``"background"`` or ``None`` (CasADi's
    virtual machine). Only SX functions with a C compiler on ``PATH`` are compiled; the sizes
    are :data:`JIT_INSTRUCTIONS` and :data:`JIT_BACKGROUND_MAX`; ``GNE_RACING_JIT`` (one of
    :data:`JIT_MODES`) narrows the policy. Raises ``ValueError`` on an unknown mode."""
    mode = os.environ.get("GNE_RACING_JIT", "auto").strip().lower() or "auto"
    if mode not in JIT_MODES:
        raise ValueError(f"GNE_RACING_JIT must be one of {', '.join(JIT_MODES)}, got {mode!r}")
    if mode == "off" or not all(f.is_a("SXFunction") for f in functions) or not compiler_available():
        return None
    total = sum(f.n_instructions() for f in functions)
    if JIT_INSTRUCTIONS[0] <= total <= JIT_INSTRUCTIONS[1]:
        return "now"
    if mode == "auto" and JIT_INSTRUCTIONS[1] < total <= JIT_BACKGROUND_MAX:
        return "background" if safe_cache() is not None else None
    return None


class CompiledNlpsol:
    """``ca.nlpsol(name, plugin, nlp, options)`` that runs compiled as soon as it can.

    The NLP's functions (its oracle and every derivative the plugin asked for) are compiled by
    :func:`jit_mode`'s policy: now, in the background (:class:`BackgroundCompile`; CasADi's
    virtual machine until the library is ready, then the library), or never. Called like the
    ``ca.Function`` it wraps; :meth:`stats` are those of the last call. Measured on the two-car
    racing game's weighted-potential NLP (IPOPT, 163k instructions): 43 ms per cold start in the
    virtual machine, 10 ms compiled (docs/realtime.md).
    """

    def __init__(self, name: str, plugin: str, nlp: dict, options: dict):
        self._name, self._plugin, self._options = name, plugin, options
        self._solver = self._last = ca.nlpsol(name, plugin, nlp, options)
        functions = [self._solver.oracle()] + [self._solver.get_function(f) for f in self._solver.get_function()]
        mode, self._background, lib = jit_mode(functions), None, None
        if mode == "now":
            with contextlib.suppress(RuntimeError, OSError):
                lib = cached_library(functions, name)
        elif mode == "background":
            self._background = BackgroundCompile(functions, name)
        self._compiled = lib is not None
        if self._compiled:
            self._solver = ca.nlpsol(name, plugin, str(lib), options)

    def solver(self) -> ca.Function:
        """The compiled solver once its library exists (adopted here), else the virtual machine's."""
        if not self._compiled and self._background is not None and self._background.poll() is not None:
            self._solver = ca.nlpsol(self._name, self._plugin, str(self._background.lib), self._options)
            self._compiled = True
        return self._solver

    def __call__(self, **arguments) -> dict:
        self._last = self.solver()
        return self._last(**arguments)

    def stats(self) -> dict:
        return self._last.stats()

    @property
    def compiled(self) -> bool:
        """Whether the solver runs compiled (checks the background compile)."""
        self.solver()
        return self._compiled

    @property
    def compiling(self) -> bool:
        """Whether a background compile may still bring the library."""
        return self._background is not None and not self.compiled and not self._background.failed

    def wait_compiled(self, timeout: float = 900.0, poll: float = 0.5) -> bool:
        """Wait up to ``timeout`` s for the compiled solver; returns whether it runs compiled."""
        deadline = time.monotonic() + timeout
        while self.compiling and time.monotonic() < deadline:
            time.sleep(poll)
        return self.compiled
