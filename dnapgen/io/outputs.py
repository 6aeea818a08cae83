"""The output seam: every file or directory dnapgen writes goes through :class:`Output`.

What the seam guarantees (Linux, local filesystem; see ``docs/outputs.md``):

Ownership
    ``force`` replaces an existing path only when the writer's recogniser (``owned``)
    identifies it as an output dnapgen wrote and it holds nothing else. Never replaced, with
    or without ``force``: a symbolic link, a mount point, the root, the home directory, the
    current directory or one of its parents, a path of another kind (a file where a
    directory is written), and any path that is, contains or lies inside one of the run's
    declared inputs (:func:`reading`). Refusals are one-line :class:`DnapgenError` s raised
    before anything is written.
Lock
    ``.NAME.lock`` next to the output, held (``flock``, exclusive, non-blocking) from the
    moment the output is opened until it is committed or aborted: a second run to the same
    name fails at once, with or without ``force``.
Temporaries
    the new output is written under ``.NAME.partial-PID.HOST``; every file is fsynced
    before the commit. A run that holds the lock removes the temporaries of that name whose
    process (same host) is gone, so a killed run leaves nothing behind after the next one.
Commit
    with ``renameat2``: ``RENAME_NOREPLACE`` when the output is new (a path that appeared
    under the final name during the run survives, and the run fails with exit status 2),
    ``RENAME_EXCHANGE`` when it replaces an older output (one atomic step: the final name
    always holds the old or the new complete output; the old one is checked again after the
    exchange and put back if it is not dnapgen's). SIGINT / SIGTERM are held back during
    the commit.
Readers
    a committed output is never modified in place; a reader that opens the directory once
    and its files relative to that handle (:func:`read_consistent`) therefore reads one
    complete output, the old or the new one, even while a ``--force`` run replaces it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import signal
import socket
import stat
import threading
from pathlib import Path

from ..errors import DnapgenError, option

LOCK_MAGIC = b"dnapgen-lock"
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
MAX_MARKER_BYTES = 64 << 20  # largest JSON file read to recognise an output (bytes)

_inputs: list[Path] = []
_exporter_outputs: list = []  # recognisers (path -> bool) of the registered exporters


def exporter_recognisers(fns) -> None:
    """Declare the exporters' recognisers: an exporter's ``--force`` may replace the output
    of any of them (all are dnapgen's own outputs)."""
    for fn in fns:
        if callable(fn) and fn not in _exporter_outputs:
            _exporter_outputs.append(fn)
_inputs_lock = threading.Lock()


COMMITTED: list[Path] = []
"""Outputs made final (renamed into place) in this process, in order: the CLI tells a
signal that arrives after its output was complete from one that interrupted it."""


# -- renameat2 ----------------------------------------------------------------------------------

def _libc_renameat2():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _libc_renameat2()


def _rename2(src, dst, flags: int) -> None:
    """renameat2(src, dst, flags); OSError with errno on failure, ENOSYS/EINVAL when the
    system or filesystem does not support it."""
    if _renameat2 is None:
        raise OSError(errno.ENOSYS, "renameat2 is not available")
    if _renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e), str(src), None, str(dst))


def rename_noreplace(src, dst) -> None:
    """Rename ``src`` to ``dst`` unless ``dst`` exists (FileExistsError then), atomically.

    Without renameat2: files use link + unlink (also no-replace); directories a plain rename,
    which refuses a non-empty ``dst`` but would replace an empty directory."""
    try:
        _rename2(src, dst, _RENAME_NOREPLACE)
        return
    except OSError as exc:
        if exc.errno not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            if exc.errno == errno.EEXIST:
                raise FileExistsError(errno.EEXIST, "exists", str(dst)) from None
            raise
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, "exists", str(dst))
    if os.path.isdir(src) and not os.path.islink(src):
        try:
            os.rename(src, dst)
        except OSError as exc:
            if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
                raise FileExistsError(errno.EEXIST, "exists", str(dst)) from None
            raise
    else:
        os.link(src, dst)
        os.unlink(src)


def exchange(a, b) -> bool:
    """Swap ``a`` and ``b`` atomically; False when the system cannot (caller falls back)."""
    try:
        _rename2(a, b, _RENAME_EXCHANGE)
        return True
    except OSError as exc:
        if exc.errno in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
            return False
        raise


# -- signals ------------------------------------------------------------------------------------

@contextlib.contextmanager
def signals_held():
    """Hold SIGINT and SIGTERM back for the duration and deliver them right after (to the
    handlers that were installed). Python-level handlers, as a process-directed signal may
    reach any thread; outside the main thread (where handlers cannot be set) a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if got:
            h = previous[got[0]]
            if callable(h):
                h(got[0], None)  # e.g. the CLI's handler or Python's: KeyboardInterrupt
            elif h != signal.SIG_IGN:
                os.kill(os.getpid(), got[0])  # default action


# -- inputs -------------------------------------------------------------------------------------

@contextlib.contextmanager
def reading(*paths):
    """Declare the run's inputs: inside the block, no :class:`Output` may be, contain or lie
    inside one of them. Names that are not existing paths (shipped profile names) are
    ignored."""
    added = []
    for p in paths:
        if p is None:
            continue
        try:
            if os.path.lexists(p):
                added.append(Path(os.path.realpath(p)))
        except (TypeError, ValueError, OSError):
            continue
    with _inputs_lock:
        _inputs.extend(added)
    try:
        yield
    finally:
        with _inputs_lock:
            for a in added:
                _inputs.remove(a)


def input_conflict(final, inputs=None) -> str | None:
    """Why ``final`` may not be written because of an input, or None."""
    real = Path(os.path.realpath(final))
    for inp in (list(_inputs) if inputs is None else
                [Path(os.path.realpath(p)) for p in inputs
                 if p is not None and os.path.lexists(p)]):
        if real == inp:
            return f"it is an input of this command ({str(inp)!r})"
        if real in inp.parents:
            return f"it contains an input of this command ({str(inp)!r})"
        if inp in real.parents:
            return f"it lies inside an input of this command ({str(inp)!r})"
    return None


# -- recognising dnapgen's outputs ---------------------------------------------------------------

def tree_entries(path) -> list[tuple[str, str]] | None:
    """(relative posix path, kind) of everything under directory ``path``, kind ``dir`` or
    ``file``; None if anything is neither a plain directory nor a regular file (a symbolic
    link, a device, a mount point) or cannot be read."""
    root = Path(path)
    out = []
    try:
        dev = root.lstat().st_dev
        stack = [root]
        while stack:
            d = stack.pop()
            with os.scandir(d) as it:
                for e in it:
                    st = e.stat(follow_symlinks=False)
                    rel = Path(e.path).relative_to(root).as_posix()
                    if stat.S_ISDIR(st.st_mode):
                        if st.st_dev != dev:
                            return None
                        out.append((rel, "dir"))
                        stack.append(Path(e.path))
                    elif stat.S_ISREG(st.st_mode):
                        out.append((rel, "file"))
                    else:
                        return None
    except OSError:
        return None
    return sorted(out)


def only_files(path, files) -> bool:
    """Whether directory ``path`` holds exactly regular files named in ``files`` (relative
    posix paths) and the directories leading to them, nothing else."""
    files = set(files)
    entries = tree_entries(path)
    if entries is None:
        return False
    dirs = {p.rsplit("/", 1)[0] for p in files if "/" in p}
    dirs |= {d.rsplit("/", i)[0] for d in list(dirs) for i in range(1, d.count("/") + 1)}
    for rel, kind in entries:
        if kind == "file" and rel not in files:
            return False
        if kind == "dir" and rel not in dirs:
            return False
    return True


def read_json_marker(path) -> dict | None:
    """The JSON object in file ``path`` (at most :data:`MAX_MARKER_BYTES`), else None."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_MARKER_BYTES:
            return None
        with open(path, "rb") as f:
            obj = json.loads(f.read())
    except (OSError, ValueError, RecursionError):
        return None
    return obj if isinstance(obj, dict) else None


# -- the output ---------------------------------------------------------------------------------

def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host"


def remove_tree(p) -> None:
    """Remove ``p`` (a directory tree, a file or a link; never follows a link)."""
    p = str(p)
    if os.path.isdir(p) and not os.path.islink(p):
        shutil.rmtree(p, ignore_errors=True)
    elif os.path.lexists(p):
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


def fsync_tree(p) -> None:
    """fsync every regular file and directory under ``p`` (and ``p``)."""
    p = str(p)
    if os.path.isdir(p) and not os.path.islink(p):
        for root, dirs, files in os.walk(p):
            for f in files:
                _fsync(os.path.join(root, f), os.O_RDONLY)
            _fsync(root, os.O_RDONLY | os.O_DIRECTORY)
    elif os.path.isfile(p):
        _fsync(p, os.O_RDONLY)


def _fsync(path, flags) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.EROFS):  # some filesystems cannot sync dirs
            raise
    finally:
        os.close(fd)


def protected_reason(final: Path) -> str | None:
    """Why the existing path ``final`` is never replaced, whoever wrote it (or None)."""
    if final.is_symlink():
        return "it is a symbolic link"
    real = Path(os.path.realpath(final))
    if real == Path(real.anchor):
        return "it is the root directory"
    try:
        if os.path.ismount(final):
            return "it is a mount point"
    except OSError:
        pass
    homes = {os.path.expanduser("~"), os.environ.get("HOME") or ""}
    if any(h and real == Path(os.path.realpath(h)) for h in homes):
        return "it is the home directory"
    try:
        cwd = Path(os.path.realpath(os.getcwd()))
        if real == cwd or real in cwd.parents:
            return "it is the current directory or one of its parents"
    except OSError:
        pass
    return None


class Output:
    """One output under construction: ``final`` (a directory if ``is_dir``) is written as
    the temporary :attr:`tmp` and becomes ``final`` on :meth:`commit`; :meth:`abort`
    removes the temporary. Checks, lock and clean-up happen here, in the constructor.

    ``force`` allows replacing an existing output that ``owned(path) -> bool`` recognises
    as dnapgen's (without ``owned`` nothing existing is ever replaced). ``inputs`` are
    paths the output must not touch (besides those declared with :func:`reading`).
    ``make_tmp=False``: the caller commits a directory it prepared elsewhere on the same
    filesystem (:meth:`commit` with ``src``).
    """

    def __init__(self, final, *, is_dir: bool, force: bool = False, owned=None, inputs=(),
                 make_tmp: bool = True):
        text = str(final)
        self.final = Path(text.rstrip("/") or text) if text.strip() else Path(text)
        self.is_dir = is_dir
        self.force = force
        self.owned = owned
        self._lock_fd = None
        self._done = False
        parent = self.final.parent
        if self.final.name == ".." or str(self.final) in (".", ".."):
            raise DnapgenError(f"output path {text!r} is a directory dnapgen never replaces (the "
                               "current directory or a parent); give a new name, e.g. --out run/")
        if text.strip() == "" or self.final.name == "":
            raise DnapgenError(f"output path {text!r} has no name; give e.g. --out run/")
        why = input_conflict(self.final) or (input_conflict(self.final, inputs) if inputs else None)
        if why:
            raise DnapgenError(f"output {text!r} is refused: {why}; choose another --out")
        if not parent.is_dir():
            raise DnapgenError(f"output directory {str(parent)!r} does not exist; create it first")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise DnapgenError(f"output directory {str(parent)!r} is not writable; choose another --out")
        self._check_existing()  # before the lock: a refusal leaves nothing, not even a lock file
        self.existed = os.path.lexists(self.final)
        self.lock_path = parent / f".{self.final.name}.lock"
        self._lock()
        try:
            self._check_existing()  # again under the lock
            self.existed = os.path.lexists(self.final)
            self._remove_stale()
            self.tmp = parent / f".{self.final.name}.partial-{os.getpid()}.{_host()}"
            if make_tmp:
                remove_tree(self.tmp)
                if is_dir:
                    self.tmp.mkdir()
        except OSError as exc:
            self._unlock()
            raise DnapgenError(f"cannot create output {str(self.final)!r}: {exc.strerror}") from None
        except BaseException:
            self._unlock()
            raise

    # -- checks --

    def _refusal(self) -> str | None:
        """Why the path now under the final name may not be replaced (None: it may, or
        nothing is there)."""
        f = self.final
        if not os.path.lexists(f):
            return None
        hint = "remove it yourself or choose another --out"
        why = protected_reason(f)
        if why is None:
            if self.is_dir and not f.is_dir():
                why = "it is a file, and this output is a directory"
            elif not self.is_dir and not f.is_file():
                why = "it is a directory, and this output is a file"
            elif self.owned is None:
                why = "this command never replaces an existing path"
            else:
                if not self._ours(f):
                    why = ("it was not written by dnapgen or holds other files"
                           if self.is_dir else "it was not written by dnapgen in this format")
        if why is None:
            return None
        return (f"--force replaces only dnapgen's own outputs, and {str(f)!r} is refused: "
                f"{why}; {hint}")

    def _ours(self, path) -> bool:
        """Whether ``path`` is an output of this writer or, for an exporter's output, of any
        exporter (``--format parquet --force`` may replace a CSV output of the same name)."""
        checks = [self.owned] + (list(_exporter_outputs) if self.owned in _exporter_outputs else [])
        for fn in checks:
            try:
                if fn is not None and fn(path):
                    return True
            except Exception:  # a recogniser that fails on a strange path: not ours
                continue
        return False

    def _check_existing(self):
        if not os.path.lexists(self.final):
            return
        if not self.force:
            raise DnapgenError(f"output {str(self.final)!r} already exists; remove it or pass "
                               f"{option('--force', 'force=True')}")
        why = self._refusal()
        if why:
            raise DnapgenError(why)

    # -- lock --

    def _lock(self):
        import fcntl
        for _ in range(10):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise DnapgenError(f"cannot create the lock {str(self.lock_path)!r} of output "
                                   f"{str(self.final)!r}: {exc.strerror}; remove it if it is "
                                   "not dnapgen's") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise DnapgenError(f"another dnapgen run is writing {str(self.final)!r} (it "
                                   f"holds {str(self.lock_path)!r}); wait for it to finish or "
                                   "choose another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_path, follow_symlinks=False).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed the file as we opened it: take the new one
                os.close(fd)
                continue
            head = os.pread(fd, len(LOCK_MAGIC), 0)
            if head and head != LOCK_MAGIC:
                os.close(fd)
                raise DnapgenError(f"{str(self.lock_path)!r} exists and is not a dnapgen lock; "
                                   "move it away or choose another --out")
            self._lock_fd = fd
            try:  # who holds it, for a person looking; the lock itself is the flock
                os.ftruncate(fd, 0)
                os.pwrite(fd, LOCK_MAGIC + f" pid {os.getpid()} host {_host()}\n".encode(), 0)
            except OSError:  # a full disk: the empty file still locks
                pass
            return
        raise DnapgenError(f"cannot lock output {str(self.final)!r}: its lock file keeps "
                           "changing; is another run starting? retry")

    def _unlock(self):
        fd, self._lock_fd = self._lock_fd, None
        if fd is None:
            return
        try:
            os.unlink(self.lock_path)  # while still held: a waiting run takes a fresh file
        except OSError:
            pass
        os.close(fd)

    def _remove_stale(self):
        """Temporaries of this name left by processes of this host that are gone (we hold
        the lock, so no live writer of this name can own one except through pid reuse)."""
        pat = re.compile(r"\." + re.escape(self.final.name) + r"\.(partial|old)-(\d+)\.(.+)$")
        host = _host()
        try:
            names = os.listdir(self.final.parent)
        except OSError:
            return
        for n in names:
            m = pat.fullmatch(n)
            if m and m.group(3) == host:
                pid = int(m.group(2))
                if pid == os.getpid() or not _alive(pid):
                    remove_tree(self.final.parent / n)

    # -- commit / abort --

    def commit(self, src=None):
        """Make the temporary (or ``src``) the final output: fsync, then one atomic rename
        (no-replace for a new output, exchange for a replaced one); the lock is released."""
        src = Path(src) if src is not None else self.tmp
        try:
            fsync_tree(src)
            with signals_held():
                self._swap(src)
                COMMITTED.append(self.final)
            _fsync(self.final.parent, os.O_RDONLY | os.O_DIRECTORY)
        except BaseException:
            if src == self.tmp:
                remove_tree(self.tmp)
            self._unlock()
            raise
        self._done = True
        self._unlock()

    def _swap(self, src: Path):
        f = self.final
        if os.path.lexists(f):
            if not self.existed or not self.force:
                raise DnapgenError(
                    f"{str(f)!r} appeared while this run was writing; it was left untouched "
                    "and this run's output was not committed; move it away and rerun "
                    "(a distributed run: with --resume)")
            why = self._refusal()
            if why:
                raise DnapgenError(why + " (it changed while this run was writing; this "
                                   "run's output was not committed)")
            if exchange(src, f):
                # ``src`` now holds what was under the final name: make sure it was ours
                mine = self._ours(src)
                if not mine or (self.is_dir != (src.is_dir() and not src.is_symlink())):
                    exchange(src, f)
                    raise DnapgenError(f"{str(f)!r} changed while this run was writing and is no "
                                       "longer a dnapgen output; it was left untouched and this "
                                       "run's output was not committed")
                old = src.with_name(f".{f.name}.old-{os.getpid()}.{_host()}")
                os.rename(src, old)
                remove_tree(old)
                return
            # no exchange on this system: move the old output aside, then rename
            old = f.with_name(f".{f.name}.old-{os.getpid()}.{_host()}")
            os.rename(f, old)
            try:
                rename_noreplace(src, f)
            except BaseException:
                rename_noreplace(old, f)
                raise
            remove_tree(old)
            return
        try:
            rename_noreplace(src, f)
        except FileExistsError:
            raise DnapgenError(
                f"{str(f)!r} appeared while this run was writing; it was left untouched "
                "and this run's output was not committed; move it away and rerun "
                "(a distributed run: with --resume)") from None

    def abort(self):
        """Remove the temporary and release the lock (safe to call more than once)."""
        if not self._done and getattr(self, "tmp", None) is not None:
            remove_tree(self.tmp)
        self._unlock()

    def __del__(self):
        # a writer that failed between opening the output and its first write: the lock
        # (still held, so still ours) goes with it
        if getattr(self, "_lock_fd", None) is not None:
            try:
                self._unlock()
            except OSError:
                pass


# -- atomic files inside a temporary directory ---------------------------------------------------

def write_file_atomic(final, write) -> None:
    """``write(tmp)`` a sibling temporary (named after host and pid, so writers on a shared
    filesystem never collide), then rename it to ``final``; the temporary is removed if
    anything fails. For files inside a directory this run owns (a temporary output or a
    partial distributed run): no lock, no ownership check."""
    final = Path(final)
    tmp = final.with_name(f".{final.name}.{socket.gethostname()}-{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, final)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def write_json_atomic(final, obj, **dump) -> None:
    """A JSON file written through :func:`write_file_atomic` (``allow_nan=False``)."""
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1, allow_nan=False, **dump)
            f.write("\n")
    write_file_atomic(final, write)


# -- consistent reads ----------------------------------------------------------------------------

def read_consistent(path, read, attempts: int = 8):
    """``read(open_member)`` where ``open_member(rel)`` opens ``rel`` (binary) relative to one
    handle on directory ``path``: all members come from the same output. If the output is
    replaced meanwhile (a member vanishes with the old directory), the read starts again."""
    last = None
    for _ in range(attempts):
        try:
            dfd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        except NotADirectoryError:
            raise DnapgenError(f"{str(path)!r} is not a directory; point at a dnapgen output "
                               "directory") from None
        try:
            def open_member(rel, _dfd=dfd):
                fd = os.open(rel, os.O_RDONLY, dir_fd=_dfd)
                return os.fdopen(fd, "rb")
            return read(open_member)
        except FileNotFoundError as exc:
            last = exc
            try:
                replaced = os.stat(path).st_ino != os.fstat(dfd).st_ino
            except OSError:
                replaced = True
            if not replaced and os.fstat(dfd).st_nlink > 0:
                raise
        finally:
            os.close(dfd)
    raise last
