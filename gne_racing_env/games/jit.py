"""Compiling CasADi functions to C: now for mid-sized problems, in the background for large ones.

CasADi's virtual machine interprets an SX function at a few ns per instruction; the same
function compiled by gcc runs 5-8x faster (the two-car racing game's Jacobian: 81 us vs
650 us). Compiling costs ~0.25 ms per instruction at ``-O1``, so :func:`jit_mode` compiles
problems of up to :data:`JIT_INSTRUCTIONS` at once (:func:`compile_functions`, a few
seconds), larger ones up to :data:`JIT_BACKGROUND_MAX` in a detached process
(:class:`BackgroundCompile`, ~40 s for the racing game) while the caller keeps using the
virtual machine. Libraries are cached in :data:`CACHE_DIR` (``GNE_RACING_CACHE``) under a hash
of the serialized functions, so each problem compiles once per machine.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

#: Where compiled CasADi functions are cached (override with ``GNE_RACING_CACHE``).
CACHE_DIR = Path(os.environ.get("GNE_RACING_CACHE", Path(tempfile.gettempdir()) / "gne_racing_cache"))


def compiler_available() -> bool:
    """Whether a C compiler for :func:`compile_functions` is on ``PATH``."""
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def library_path(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)) -> Path:
    """Where the compiled ``functions`` live in :data:`CACHE_DIR`: keyed by a hash of their
    serialized expression graphs, the compiler flags and the CasADi version."""
    digest = hashlib.sha256(" ".join((ca.__version__, *flags)).encode())
    for f in functions:
        digest.update(f.serialize().encode())
    return CACHE_DIR / f"{name}_{digest.hexdigest()[:20]}.so"


def _write_source(functions: list[ca.Function], lib: Path) -> Path:
    """C source of ``functions`` (common subexpressions eliminated first: ~10% fewer
    operations on the racing game) next to ``lib``; returns its path."""
    cg = ca.CodeGenerator(f"{lib.stem}.c", {"with_header": False})
    for f in functions:
        if f.is_a("SXFunction"):
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            f = ca.Function(f.name(), ins, [ca.cse(out) for out in f.call(ins)], f.name_in(), f.name_out())
        cg.add(f)
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=CACHE_DIR) as tmp:
        cg.generate(tmp + os.sep)
        source = lib.with_suffix(f".{os.getpid()}.c")
        os.replace(Path(tmp, f"{lib.stem}.c"), source)
    return source


def _compile_command(source: Path, lib: Path, flags: tuple[str, ...]) -> tuple[list[str], Path]:
    """The compiler call building ``source`` into a partial file, and that file (renamed to
    ``lib`` when complete, so a library in the cache is always whole)."""
    partial = lib.with_suffix(f".{os.getpid()}.tmp")
    return [os.environ.get("CC", "gcc"), *flags, "-shared", "-fPIC", str(source), "-o", str(partial), "-lm"], partial


def compile_functions(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)) -> list[ca.Function]:
    """The same functions compiled to C and loaded with ``ca.external`` (waits for the compiler).

    The shared library is cached at :func:`library_path`, so the same problem compiles once
    per machine. Raises ``RuntimeError`` when compiling fails.
    """
    lib = library_path(functions, name, flags)
    if not lib.exists():
        source = _write_source(functions, lib)
        cmd, partial = _compile_command(source, lib, flags)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {name} failed: {proc.stderr.strip()[:500]}")
            os.replace(partial, lib)
        finally:
            source.unlink(missing_ok=True)
            partial.unlink(missing_ok=True)
    return [ca.external(f.name(), str(lib)) for f in functions]


class BackgroundCompile:
    """Compiles ``functions`` to :func:`library_path` in a detached process (it finishes even
    if this one exits; ``flock`` makes the machine's background compiles take turns).

    :meth:`poll` returns the compiled functions once the library exists (else ``None``);
    :attr:`failed` says the compile failed (``<library>.failed``; the compiler's output is
    kept in ``<library>.log``), was killed, or could not start (e.g. an unwritable cache).
    Several processes asking for the same library start one compile between them: the
    first leaves a ``<library>.building`` marker, the others wait for the library.
    """

    #: A marker older than this (s) is left over from a killed compile and is ignored.
    STALE_MARKER = 1800.0

    def __init__(self, functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)):
        self.names = [f.name() for f in functions]
        self.lib = library_path(functions, name, flags)
        self.marker, self.log = self.lib.with_suffix(".building"), self.lib.with_suffix(".log")
        self.failed_marker = self.lib.with_suffix(".failed")
        if not (self.lib.exists() or self.failed_marker.exists() or self._building_elsewhere()):
            try:
                self._start(functions, flags)
            except OSError:  # no cache to write to: nothing runs, so `failed` holds
                with contextlib.suppress(OSError):
                    self.marker.unlink()

    def _start(self, functions: list[ca.Function], flags: tuple[str, ...]) -> None:
        source = _write_source(functions, self.lib)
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
        script = (f"if {q}; then mv -f {partial} {lib}; rm -f {log}; else touch {failed}; fi; "
                  f"rm -f {partial} {marker} {shlex.quote(str(source))}")
        lock = shutil.which("flock")
        argv = [lock, str(CACHE_DIR / "compile.lock"), "sh", "-c", script] if lock else ["sh", "-c", script]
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
        return self.failed_marker.exists() or not (self.lib.exists() or self._building_elsewhere())

    def poll(self) -> list[ca.Function] | None:
        """The compiled functions if the library is ready, else ``None``."""
        if not self.lib.exists():
            return None
        return [ca.external(n, str(self.lib)) for n in self.names]


#: ``jit=None`` compiles ``F`` and ``dF/dz`` right away when together they have this many CasADi
#: instructions (lower, upper): below, compiling saves microseconds per solve for a gcc start;
#: above, the one-time compile grows past a few seconds (~0.25 ms per instruction at ``-O1``).
JIT_INSTRUCTIONS = (2_000, 25_000)
#: Up to this many instructions ``jit=None`` compiles in the background instead (the two-car
#: racing game, ~140k: ~40 s and ~1.4 GB once per machine, then an 8x faster Jacobian; the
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
        return "background"
    return None
