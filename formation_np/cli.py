"""What every command-line tool of the package shares: one-line errors, safe output folders,
strict JSON, and bounds on the work and memory a command may ask for.

A user's mistake must end in **one line on stderr naming the argument, and exit code 2** —
never a traceback, and never a silently wrong result. The pieces:

* :class:`ArgumentParser` — argparse whose errors are one line (``prog: error: --x: ...``);
* :func:`guard` — runs a CLI body and turns a :class:`ValueError` / :class:`TypeError` /
  :class:`OSError` into that one line and exit 2 (the library raises those for bad input);
* :func:`positive_int`, :func:`nonnegative_int`, :func:`int_in`, :func:`seed`,
  :func:`blas_threads`, :func:`nonempty`, :func:`finite_float` — argparse types;
* :func:`output_dir` — an ``--out`` folder that exists, is a folder and can be written;
* :func:`write_atomic`, :func:`save_figure` — the one way a CLI writes a whole file: atomically
  (a temporary file renamed over the target) and never through a symlink planted at the target
  (:func:`open_nofollow` for the logs a run appends to);
* :func:`dumps` — JSON with ``null`` where a number is NaN or infinite (``NaN`` is not JSON);
  :func:`print_report` — a result as one JSON object or one ``key: value`` line an entry;
* :func:`read_regular_file` — a small input file, refused if it is a FIFO, a device or too big;
* :func:`check_memory` (and :func:`formation_np.evaluation.rollouts.check_rollout_budget`, beside
  the rollouts it bounds) — refuse, before allocating, a command whose estimated memory or work
  exceeds the bounds below.

Bounds (documented here, said again in each error):

* ``MAX_ROLLOUT_BYTES`` = 2 GiB: the estimated peak memory of a command's evaluation rollouts
  (:func:`formation_np.evaluation.rollouts.rollout_memory`: the records of a batch, about 145 bytes per
  robot and step with the metrics' work on them, and one step's O(B N (N + O)) work);
* ``MAX_AGENT_STEPS`` = 10^9 robot-steps in one command's rollouts (about 15 minutes at the
  measured ~1.2 M agent-steps/s);
* ``MAX_MEMORY_FRACTION`` = 0.8 of the machine's physical memory, and at most ``MAX_MEMORY_BYTES``
  = 16 GiB, for a training run's replay buffer, networks and minibatch.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

GiB = 1 << 30
MAX_ROLLOUT_BYTES = 2 * GiB
MAX_AGENT_STEPS = 10 ** 9
MAX_MEMORY_BYTES = 16 * GiB
MAX_MEMORY_FRACTION = 0.8


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``prog: error: message`` on stderr, exit code 2 (argparse
    itself prints the whole usage block first, which buries the one line that matters)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def file_backend() -> None:
    """Draw to files only (matplotlib's Agg backend). The CLIs call this in their main(), never
    at import: a notebook that imports the package keeps its inline backend."""
    import matplotlib.pyplot as plt
    plt.switch_backend("Agg")


def fail(prog: str, message) -> int:
    """Print the one-line error ``prog: error: message`` and return exit code 2."""
    print(f"{prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def guard(prog: str, body, *args, **kwargs) -> int:
    """Run ``body(*args, **kwargs)`` (a CLI's work, returning its exit code) and turn bad input
    into one line on stderr and exit 2: ValueError and TypeError (the library's answer to a bad
    argument), OSError (a path that cannot be read or written: the message names the path),
    RecursionError (absurdly deep JSON). A stop the command did not handle itself (Ctrl-C, or a
    :class:`formation_np.training.resume.TrainingStopped` with its ``signum``) is one line ``stopped: ...``
    and exit 128 + the signal's number, as a shell reports it."""
    try:
        return body(*args, **kwargs)
    except KeyboardInterrupt as e:
        print(f"stopped: {e or 'interrupted'}", file=sys.stderr)
        return 128 + int(getattr(e, "signum", 2))           # 2: SIGINT
    except (ValueError, TypeError) as e:
        return fail(prog, e)
    except OSError as e:
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        return fail(prog, f"{e.strerror or e}{where}")
    except RecursionError:
        return fail(prog, "input nested too deeply")


def one_line_errors(prog: str):
    """Decorator for a CLI's ``main(argv)``: run it through :func:`guard`."""
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            return guard(prog, fn, *args, **kwargs)
        return wrapper
    return deco


# ---- argparse types ---------------------------------------------------------------------------
def positive_int(text: str) -> int:
    """An integer >= 1 written as digits (``1.5``, ``true`` and ``1e3`` are refused)."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def nonnegative_int(text: str) -> int:
    """An integer >= 0 written as digits."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return v


def int_in(lo: int, hi: int, what: str = ""):
    """An argparse type: an integer in [``lo``, ``hi``] written as digits; ``what`` (e.g.
    "episodes") is said in the error after the range."""
    def parse(text: str) -> int:
        v = _int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}]"
                                             f"{' ' + what if what else ''}, got {text!r}")
        return v
    parse.__name__ = f"integer in [{lo}, {hi}]"
    return parse


#: the seeds a CLI takes (--seed): [0, 2**63 - 1], the range of the seeds a configuration
#: holds (``EnvConfig.link_seed``) and of a signed 64-bit integer in a checkpoint's metadata
MAX_SEED = 2 ** 63 - 1


def seed(text: str) -> int:
    """A seed: an integer in [0, ``MAX_SEED``] = [0, 2**63 - 1]."""
    return int_in(0, MAX_SEED, "(2**63 - 1)")(text)


def blas_threads(text: str) -> int:
    """--blas-threads: an integer in [1, ``formation_np.blas_threads.MAX_BLAS_THREADS``] (256)."""
    from formation_np.blas_threads import MAX_BLAS_THREADS
    return int_in(1, MAX_BLAS_THREADS)(text)


def _int(text: str) -> int:
    s = text.strip().replace("_", "")
    if not s.lstrip("+-").isdigit() or len(s) > 30:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}")
    return int(s)


def nonempty(text: str) -> str:
    """A name or path that is not empty nor only blanks (``--scenario "$UNSET"``): refused
    here, where the flag is named, not later as the path ``.``."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must not be empty (an unset variable?), got {text!r}")
    return text


def finite_float(text: str) -> float:
    """A finite number (``nan`` and ``inf`` are refused)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


# ---- output ------------------------------------------------------------------------------------
def output_dir(path, arg: str = "--out") -> Path:
    """Create (if needed) and return the output folder ``path``; ValueError naming ``arg`` if it
    is empty, is a file, lies below a file, or cannot be written."""
    if path is None or str(path).strip() == "":
        raise ValueError(f"{arg} must name a folder, got an empty path")
    p = Path(path)
    for parent in [p, *p.parents]:
        if parent.exists() and not parent.is_dir():
            what = "is a file" if parent == p else f"lies below the file {parent}"
            raise ValueError(f"{arg} {p} {what}; give a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{arg} {p} cannot be created ({e.strerror or e})") from None
    try:                               # os.access is not enough (read-only mounts, ACLs): try it
        fd, probe = tempfile.mkstemp(dir=p, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ValueError(f"{arg} {p} is not writable ({e.strerror or e})") from None
    return p


def output_file(path, arg: str, inputs: dict | None = None) -> Path:
    """An output file's path: not empty, not a folder (nor written as one, ``dir/``), not a
    symlink, none of the files ``inputs`` (flag -> path) the work reads (the output would
    replace it), its folder created (as :func:`output_dir`)."""
    if path is None or str(path).strip() == "":
        raise ValueError(f"{arg} must name a file, got an empty path")
    p = Path(path)
    for flag, src in (inputs or {}).items():
        if src is not None and Path(src).exists() and p.exists() and p.resolve() == Path(src).resolve():
            raise ValueError(f"{arg} and {flag} name the same file {path}: the output would replace "
                             "what is read; give another name")
    if p.is_dir() or str(path).endswith(("/", os.sep)):
        raise ValueError(f"{arg} {path} is a folder; give a file name")
    check_writable_target(p, arg)
    output_dir(p.parent if str(p.parent) else ".", arg=f"{arg}'s folder")
    return p


def finite_or_none(x):
    """``x`` with every NaN or infinite float (also inside dicts, lists and tuples) replaced by
    None, so that it can be written as strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    if hasattr(x, "item") and getattr(x, "ndim", None) == 0:        # a NumPy scalar
        return finite_or_none(x.item())
    return x


def dumps(obj, **kwargs) -> str:
    """``json.dumps`` that writes null for NaN and infinities (never the non-JSON ``NaN``)."""
    return json.dumps(finite_or_none(obj), allow_nan=False, **kwargs)


def print_report(d: dict, as_json: bool) -> None:
    """One JSON object, or one 'key: value' line per entry (the CLIs' two output forms)."""
    if as_json:
        print(dumps(d))           # strict JSON: NaN and infinities are written as null
    else:
        width = max(map(len, d)) + 2
        for key, v in d.items():
            print(f"{key:>{width}}: {v}")


# ---- bounds ------------------------------------------------------------------------------------
def memory_bound() -> int:
    """The largest estimated memory a training run may ask for, bytes: ``MAX_MEMORY_FRACTION``
    of the physical memory, at most ``MAX_MEMORY_BYTES``."""
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        phys = MAX_MEMORY_BYTES
    return int(min(MAX_MEMORY_BYTES, MAX_MEMORY_FRACTION * phys))


def check_memory(need: int, what: str) -> None:
    """Refuse ``what`` if its estimated memory ``need`` (bytes) exceeds :func:`memory_bound`."""
    bound = memory_bound()
    if need > bound:
        raise ValueError(f"{what} needs about {need / GiB:.1f} GiB, more than the bound of "
                         f"{bound / GiB:.1f} GiB (formation_np.cli.memory_bound: "
                         f"{MAX_MEMORY_FRACTION:.0%} of the physical memory, at most "
                         f"{MAX_MEMORY_BYTES / GiB:.0f} GiB)")


# ---- small input files -------------------------------------------------------------------------
def read_regular_file(path, what: str, max_bytes: int) -> str:
    """The text (UTF-8) of the regular file ``path``, at most ``max_bytes``; ValueError naming
    ``what`` (e.g. "scenario file", "--ppo") and the path otherwise. Opened without blocking, so
    a FIFO or a device is refused, not read (nor waited on); read in bounded chunks, so a file
    that grows meanwhile (or /dev/zero behind a symlink) cannot fill the memory."""
    import stat
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except (FileNotFoundError, NotADirectoryError, ValueError):     # ValueError: a NUL in the path
        raise ValueError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is not a regular file (a directory)") from None
    except OSError as e:
        raise ValueError(f"{what} {path} cannot be read ({e.strerror or e})") from None
    too_big = ValueError(f"{what} {path} is larger than {max_bytes} bytes")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                    else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket")
            raise ValueError(f"{what} {path} is not a regular file ({kind})")
        if st.st_size > max_bytes:
            raise too_big
        chunks, size = [], 0
        while size <= max_bytes:                      # bounded even if the file grows meanwhile
            chunk = os.read(fd, max_bytes + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as e:
        raise ValueError(f"{what} {path} cannot be read ({e.strerror or e})") from None
    finally:
        os.close(fd)
    if size > max_bytes:
        raise too_big
    try:
        return b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {path} is not valid JSON: {e}") from None


# ---- files that must not be shared or redirected ---------------------------------------------
def open_nofollow(path, mode: str = "w"):
    """Open a text file for writing ("w", truncating) or appending ("a") without following a
    symlink at ``path``: a symlink planted in an output folder must not redirect the write to
    its target. ValueError if ``path`` is a symlink or not a regular file."""
    path = check_writable_target(path)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if mode == "a" else os.O_TRUNC)
    flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as e:
        raise ValueError(f"cannot write {path} ({e.strerror or e})") from None
    return os.fdopen(fd, mode, newline="")


def check_writable_target(path, arg: str | None = None) -> Path:
    """ValueError (naming ``arg`` if given) unless ``path`` is absent or a regular file: a
    symlink (whose target a write would replace or follow) and a folder are refused. Call it
    before the work, for every file the work will write; :func:`write_atomic` calls it again."""
    path = Path(path)
    what = f"{arg} {path}" if arg else str(path)
    if path.is_symlink():
        raise ValueError(f"{what} is a symlink; refusing to write through it (remove it)")
    if path.exists() and not path.is_file():
        raise ValueError(f"{what} exists and is not a regular file (remove it or choose another name)")
    return path


def write_atomic(path, content, arg: str | None = None) -> Path:
    """Write the whole file ``path``: ``content`` is bytes, a str (UTF-8), or a callable
    ``content(f)`` that writes into the binary file object ``f``.

    The data goes into a new temporary file beside the target (``.NAME.PID.HEX.tmp`` plus the
    target's suffix, opened with O_EXCL | O_NOFOLLOW, so never an existing file or link), is
    flushed to disk, and is renamed over ``path`` (atomic on POSIX: a reader, or a run killed at
    any moment, sees the old file or the new one). A symlink or a folder at ``path`` is refused
    (:func:`check_writable_target`). An OSError becomes a ValueError naming ``path`` (never the
    temporary file); the temporary file is removed on any error."""
    import secrets
    path = check_writable_target(path, arg)
    folder = path.parent if str(path.parent) else Path(".")
    tmp = folder / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) \
        | getattr(os, "O_BINARY", 0)
    try:
        try:
            fd = os.open(tmp, flags, 0o666)          # mode 0o666 minus the umask, like any file
            with os.fdopen(fd, "wb") as f:
                if callable(content):
                    content(f)
                else:
                    f.write(content.encode() if isinstance(content, str) else bytes(content))
                f.flush()
                os.fsync(f.fileno())      # the data is on disk before the rename makes it the file
            check_writable_target(path, arg)       # (planted while we wrote: still refused)
            os.replace(tmp, path)
        except OSError as e:
            raise ValueError(f"cannot write {path} ({e.strerror or e})") from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return path


def figure_format(path, arg: str) -> str:
    """The image format matplotlib would write for the file name ``path`` (its suffix: png,
    pdf, svg, ...); ValueError naming ``arg`` if it has none or matplotlib cannot write it.
    Check it before the work that draws the figure."""
    from matplotlib.backend_bases import FigureCanvasBase
    fmt = Path(path).suffix[1:].lower()
    known = FigureCanvasBase.get_supported_filetypes()
    if fmt not in known:
        raise ValueError(f"{arg} {path}: give a file name ending in one of "
                         f"{', '.join('.' + k for k in sorted(known))}")
    return fmt


def save_figure(fig, path, dpi: int = 100, arg: str | None = None) -> Path:
    """``fig.savefig`` through :func:`write_atomic` (the format from the file's suffix)."""
    fmt = figure_format(path, arg or "the figure")
    return write_atomic(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi), arg)


class FolderLock:
    """An exclusive lock on an output folder: the file ``FOLDER/.lock``, locked with
    ``fcntl.flock``, so that two runs cannot write into one folder at once. The kernel drops
    the lock when the process ends, even by SIGKILL, so a dead run never leaves the folder
    locked. Where there is no ``fcntl`` (Windows) the lock is a no-op. Use as a context manager
    or call :meth:`acquire` / :meth:`release`."""

    def __init__(self, folder, what: str = "a training run"):
        self.path, self.what, self._fd = Path(folder) / ".lock", what, None

    def acquire(self) -> "FolderLock":
        try:
            import fcntl
        except ImportError:
            return self
        if self.path.is_symlink():
            raise ValueError(f"{self.path} is a symlink; refusing to use it as a lock")
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ValueError(f"{self.path.parent} is in use by another process ({self.what} holds "
                             f"{self.path}); wait for it to end or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)            # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
