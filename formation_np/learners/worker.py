"""The approximators' update on the second core: one worker process over shared memory.

Why it can run beside the rest of an update (the steps of :mod:`formation_np.learners.maddpg`'s
docstring, :meth:`~formation_np.learners.maddpg.MADDPG.update`):

* step 1, the approximators' fit of Eq. (12) and its Adam step, reads only the replayed
  (o_j, a_j) and writes only the approximators and their Adam moments;
* of steps 2-4 (critic targets (13), critics (11), actors (10)) only the critic targets read
  an approximator, and then a *target* approximator, which changes only in step 5, the soft
  updates at the end of the update.

So the worker takes all of the approximators' part, the target approximators' means of
Eq. (13) included, and this process all the rest. One update; time runs down, the two columns
run at the same time, arrows are messages (with ``critic_input="own"`` no critic target needs
the means: the command is GO, and the worker starts with Eq. (12))::

    this process                                       the worker
    ------------                                       ----------
    write (o, a, o') into shared memory
    "go" (GO_MEANS) -------------------------------->  the target approximators' means on o'_j
    forward passes whose inputs no step of this          (the a'_j of Eq. (13)), written into
      update changes: the critics' of (11), the          shared memory
      target actors', the actors' of (10)
    wait <-------------------------------------------  "means ready" (MEANS)
    the target critics' Q'(s', a') and y of (13);      Eq. (12) forward and backward, clip,
      the critics' backward pass, clip, Adam;            Adam step, soft update of the target
      the actors' step, Eq. (10); the soft               approximators (safe: their only use
      updates of the actors' and critics' targets        in this update, the means, is done)
    wait <-------------------------------------------  "done" (DONE): the loss, and the
                                                         approximators' mean actions (for the
                                                         diagnostic ``approx_error``)

Each side does exactly the arithmetic of the one-process update, on the same arrays, and
neither writes what the other reads in between: the result is bit for bit the one-process
result, whichever side finishes first (``tests/test_parallel.py``).

The shared learner (:mod:`formation_np.learners.parameter_sharing`, :class:`ParallelSharedMADDPG`) splits the same
way: its one approximator's fit of Eq. (12) on the S k neighbour slots and its target's means
on the next ones, the a'_j of Eq. (13), are the worker's; the critic's and the actor's steps
this process's. Its diagnostic ``approx_error`` compares the approximator with the live actor
*before* the actor's step: this process computes the actor's actions on the neighbour slots
while it waits for the means, and the worker returns the approximator's means there with
"done" (``tests/test_parallel_shared.py``). Which arrays cross the block for each learner is
:func:`worker_arrays`.

The worker is a fresh ``python -m formation_np.learners.worker`` process (not a fork: safe beside
threads, in notebooks, on macOS, and in scripts without an ``if __name__ == "__main__"`` guard).
It builds its own learner (the start message says which) and points its approximators, their targets and their Adam
moments at the shared block: an unnamed file in /dev/shm that both processes ``mmap``, every
array a NumPy view into it. The minibatch and the results pass through the same block; the
messages, which say *when* something is ready, are a few numbers packed with ``struct`` on the
worker's stdin and on a pipe of its own: a command with the batch size, Adam's step count and
learning rate, the number of the go and the BLAS thread count; a reply with its status, the
go's number and the loss. After an update stopped part-way (an error, a Ctrl-C), a SYNC
message drops whatever replies are left, so the next update cannot read them.

No wait on the worker is without a bound: the start waits at most ``START_TIMEOUT``, a reply at
most ``REPLY_TIMEOUT`` (or longer in proportion to the slowest update so far, for a very large
network), and once a stop was asked for (SIGTERM or Ctrl-C: ``stop_when`` of either learner)
at most ``STOP_GRACE``. A worker that misses its deadline (stopped with ``kill -STOP``, wedged)
is killed and the wait raises :class:`WorkerError`; the train CLI turns that into exit code 4
and a hint to resume from the last checkpoint. Waking a process
that waits on a pipe took ~12 us on the 2-core development machine (a ping-pong of one byte;
~0.7 us spinning on shared memory, which would burn the core a second training needs). A process and not a
thread, because NumPy's hundreds of small calls an update each hold Python's global
interpreter lock: a thread version measured slower (benchmarks/README.md).
"""
from __future__ import annotations

import json
import math
import mmap
import os
import select
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import time
import warnings
import weakref
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np

from formation_np.config import TrainConfig, config_from_json, config_to_json
from formation_np.learners.maddpg import MADDPG
from formation_np.blas_threads import get_threads, keep_freed_memory, set_threads
from formation_np.learners.parameter_sharing import SharedMADDPG

try:
    import fcntl                        # POSIX; elsewhere the worker cannot start anyway
except ImportError:                     # (no pass_fds): the one-process fallback
    fcntl = None

GO, GO_MEANS, QUIT, SYNC = 1, 2, 3, 4   # commands (GO_MEANS: the means of Eq. (13) first)
DONE, NON_FINITE, MEANS, SYNCED = 0, 1, 2, 3                                # replies
# command, S (SYNC: its tag), Adam's step count before the step, lr, the go's number, BLAS threads
_MSG = struct.Struct("<iiqdqi")
# status, tag (of a SYNC), the go's number, Adam's step count after it, loss
_REPLY = struct.Struct("<iiqqd")
_ALIGN = 64                             # every array starts on its own cache line

#: seconds the worker has to start (a fresh Python importing NumPy, on a loaded machine)
START_TIMEOUT = 120.0
#: seconds the worker has at least for one reply; more for a slow update: ``_SLOW_FACTOR`` times
#: the slowest update so far, or the time this process spent on its own part of the update
REPLY_TIMEOUT = 60.0
_SLOW_FACTOR = 20.0
#: seconds the worker still has to reply once a stop was asked for (at least three times the
#: slowest update so far): SIGTERM and Ctrl-C are honoured within a few seconds in every state
STOP_GRACE = 2.0
_POLL_MS = 100                          # how often a wait looks at the stop request and the clock


class WorkerError(RuntimeError):
    """The approximators' worker process ended, or replied out of turn."""


def _ended(proc) -> WorkerError:
    try:
        code = proc.wait(timeout=1)          # reaped, so that the exit code is known
    except subprocess.TimeoutExpired:
        code = None
    return WorkerError(f"the approximators' worker process ended (exit code {code}); its "
                       "error, if any, is printed above")


class WorkerArrays(NamedTuple):
    """The arrays of one update that pass through the shared block, for a minibatch of S:
    ``inputs`` name -> shape, what this process writes and the worker reads; ``means_args`` and
    ``gradient_args``, the inputs' names in the order the learner's ``target_means`` and
    ``approx_gradient`` take them; ``outputs`` "m_next" (the target means of Eq. (13)) and
    "mean" (the approximators' means for ``approx_error``) -> shape, what the worker writes."""
    inputs: dict
    means_args: tuple
    gradient_args: tuple
    outputs: dict


def worker_arrays(agent, S: int) -> WorkerArrays:
    """:class:`WorkerArrays` of ``agent`` (a :class:`MADDPG` or a :class:`SharedMADDPG`) for a
    minibatch of S: the per-agent learner's joint rows, the observations with their ones
    column, or the shared learner's S k neighbour slots."""
    O, A = agent.O, agent.A
    if isinstance(agent, SharedMADDPG):
        k = agent.k
        return WorkerArrays({"next_nbr_obs": (S, k, O), "nbr_obs": (S, k, O),
                             "nbr_act": (S, k, A), "nbr_mask": (S, k)},
                            ("next_nbr_obs",), ("nbr_obs", "nbr_act", "nbr_mask"),
                            {"m_next": (S * k, A), "mean": (agent.error_rows(S), A)})
    N, K = agent.N, agent.approx.K
    return WorkerArrays({"xn": (S, N, O + 1), "xo": (S, N, O + 1), "act": (S, N, A)},
                        ("xn",), ("xo", "act"), {"m_next": (K, S, A), "mean": (K, A, S)})


def layout(agent) -> dict:
    """The shared block's arrays for ``agent``: name -> (shape, offset in bytes); and "size" in
    bytes. The approximators' parameters, targets and Adam moments (K, P), then every array
    of :func:`worker_arrays`, flat, sized for ``config.batch_size`` (a smaller batch uses
    their start)."""
    K, P = agent.approx.params.shape
    io = worker_arrays(agent, agent.config.batch_size)
    shapes = {"approx.params": (K, P), "approx.target": (K, P), "approx.M": (K, P),
              "approx.V": (K, P),
              **{name: (math.prod(shape),) for name, shape in {**io.inputs, **io.outputs}.items()}}
    item = np.dtype(agent.config.dtype).itemsize
    out, off = {}, 0
    for name, shape in shapes.items():
        out[name] = (shape, off)
        off += -(-math.prod(shape) * item // _ALIGN) * _ALIGN
    out["size"] = off
    return out


def _learner_spec(agent) -> dict:
    """The start message's description of the learner: which one, and its sizes."""
    if isinstance(agent, SharedMADDPG):
        return {"learner": "shared", "obs_dim": agent.O, "act_dim": agent.A, "k": agent.k}
    return {"learner": "per_agent", "n_agents": agent.N, "obs_dim": agent.O, "act_dim": agent.A}


def _learner_from_spec(spec: dict, cfg: TrainConfig):
    """The worker's own learner of :func:`_learner_spec`'s description (its approximators'
    arrays are then pointed at the shared block; the other weights are never read)."""
    rng = np.random.default_rng(0)
    if spec["learner"] == "shared":
        return SharedMADDPG(spec["obs_dim"], spec["act_dim"], spec["k"], cfg, rng)
    if spec["learner"] == "per_agent":
        return MADDPG(spec["n_agents"], spec["obs_dim"], spec["act_dim"], cfg, rng)
    raise ValueError(f"unknown learner {spec['learner']!r}")


def _part(views: dict, name: str, shape) -> np.ndarray:
    """The start of the flat shared array ``name`` as an array of ``shape`` (a view)."""
    return views[name][:math.prod(shape)].reshape(shape)


def _views(buf, lay: dict, dtype) -> dict:
    return {name: np.ndarray(v[0], dtype, buf, v[1]) for name, v in lay.items() if name != "size"}


def _adopt(agent: MADDPG, views: dict, copy: bool) -> None:
    """Point the approximators, their targets and their Adam moments at the shared ``views``
    (copying the current values in first if ``copy``)."""
    agent.approx.use_params(views["approx.params"], copy)
    agent.targets["approx"].use_params(views["approx.target"], copy)
    agent.opts["approx"].use_arrays(agent.approx.params, views["approx.M"], views["approx.V"], copy)


def _read(fd: int, n: int) -> bytes:
    data = b""
    while len(data) < n:
        part = os.read(fd, n - len(data))
        if not part:
            return data
        data += part
    return data


class ApproxWorker:
    """The main process's end of the worker: starts it, hands it updates, collects the results.

    Parameters
    ----------
    agent : the learner whose approximators the worker takes over (their arrays move into
        shared memory; the agent keeps reading and writing them as before): a
        :class:`MADDPG` or a :class:`SharedMADDPG`
    """

    def __init__(self, agent):
        cfg = agent.config
        self.max_batch = cfg.batch_size
        lay = layout(agent)
        # the shared block: an unnamed file mapped by both processes (nothing to clean up: the
        # memory goes when the last mapping does), passed to the worker as an open descriptor
        with tempfile.TemporaryFile(dir="/dev/shm" if os.path.isdir("/dev/shm") else None) as f:
            f.truncate(lay["size"])
            if hasattr(os, "posix_fallocate"):
                # the pages now: a full /dev/shm is an OSError here (and the one-process
                # fallback), not a SIGBUS at the first write into a sparse file
                os.posix_fallocate(f.fileno(), 0, lay["size"])
            block = mmap.mmap(f.fileno(), lay["size"])
            self.views = _views(block, lay, agent.actors.dtype)
            _adopt(agent, self.views, copy=True)
            self._start(agent, f.fileno(), lay["size"])

    def _start(self, agent, block_fd: int, size: int) -> None:
        self.owner = os.getpid()
        self._go = self._tag = 0                 # the last go's number, the last SYNC's tag
        self.dirty = False                       # a go whose replies may still be in the pipe
        self.reply_timeout = REPLY_TIMEOUT       # see the module docstring
        self.should_stop = None                  # a callable: True once a stop was asked for
        self._slowest = 0.0                      # seconds, the slowest update so far (go to DONE)
        self._t_go = time.monotonic()
        spec = {"fd": block_fd, "size": size, **_learner_spec(agent),
                "config": config_to_json(agent.config), "blas_threads": get_threads()}
        reply_r, reply_w = os.pipe()
        # descriptors 0-2 become the worker's stdio: with one of ours closed (a script run as
        # ``python x.py <&-``) the block or the pipe may have got one of those numbers
        reply_w = _above_stdio(reply_w, close=True)
        spec["fd"] = moved = _above_stdio(block_fd)
        # this very formation_np, even when it was found through a sys.path entry of this
        # process only: its folder is the worker's cwd (first on the path of ``-m``) and on
        # PYTHONPATH. BLAS threads: as many as this process has (serve() sets them; OpenBLAS's
        # numbers depend on the count), one to start with
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               "MKL_NUM_THREADS": "1", "PYTHONPATH": path}
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "formation_np.learners.worker", str(reply_w)],
                stdin=subprocess.PIPE, pass_fds=(reply_w, moved), env=env, cwd=root,
                start_new_session=True)          # Ctrl-C goes to us, not the worker: see serve()
        except BaseException as e:
            for fd in {reply_r, reply_w, moved} - {block_fd}:
                os.close(fd)
            if isinstance(e, (AssertionError, ValueError)):   # Windows asserts: no pass_fds
                raise OSError(f"cannot pass descriptors to a process here ({e})") from None
            raise
        for fd in {reply_w, moved} - {block_fd}:
            os.close(fd)
        self._out, self._in = self._proc.stdin.fileno(), reply_r
        self._poller = select.poll() if hasattr(select, "poll") else None
        if self._poller is not None:
            self._poller.register(reply_r, select.POLLIN)
        # stops the worker and frees the block on close(), garbage collection or exit
        self._closer = weakref.finalize(self, _shutdown, self._proc, reply_r, self.owner)
        os.write(self._out, (json.dumps(spec) + "\n").encode())
        try:
            self._await(START_TIMEOUT, "to start")
        except WorkerError as e:
            self.close()
            raise RuntimeError(str(e)) from None         # (the one-process fallback)
        except BaseException:      # a stop (SIGTERM, Ctrl-C) while it starts: nothing to keep
            self._proc.kill()
            self.close()
            raise
        if _read(self._in, 5) != b"ready":
            self.close()
            raise RuntimeError("the approximators' worker process did not start "
                               "(its error, if any, is printed above)")

    def go(self, inputs: dict, S: int, adam_t: int, lr: float, means: bool) -> None:
        """Start the approximators' part of an update on a minibatch of S: ``inputs`` the
        arrays of :func:`worker_arrays` by name (copied into the shared block); Adam's step
        count before the step and its learning rate (this process's optimiser's, so that a
        change to it counts); ``means``: compute the target approximators' means first
        (:meth:`means`)."""
        for name, x in inputs.items():
            _part(self.views, name, x.shape)[...] = x     # one copy, strided or not
        self.dirty = True                # until its last reply is read: see resync()
        self._go += 1
        self._t_go = time.monotonic()
        self._send(GO_MEANS if means else GO, S, adam_t, lr)

    def means(self, shape: tuple) -> np.ndarray:
        """Wait for the target approximators' means, of ``shape`` as the learner's
        ``target_means`` gives them (a view of the shared block)."""
        self._reply(MEANS)
        return _part(self.views, "m_next", shape)

    def wait(self, shape: tuple) -> tuple[float, bool, np.ndarray]:
        """Wait for the end of the approximators' part: (loss, finite, their mean actions of
        ``shape`` as the learner's ``approx_gradient`` gives them, a view of the shared block)."""
        status, loss = self._reply(DONE, NON_FINITE)
        self.dirty = False
        self._slowest = max(self._slowest, time.monotonic() - self._t_go)
        return loss, status == DONE, _part(self.views, "mean", shape)

    def resync(self, adam_t: int, stopping: bool = False) -> int:
        """After an update stopped anywhere between :meth:`go` and :meth:`wait` (an error, a
        Ctrl-C, even one that lost a reply already read, or a go never written): send SYNC and
        drop every reply up to SYNC's own, so that the pipe is empty and the worker idle.
        ``adam_t`` is this process's Adam step count before that go; returns the count after
        it, as the worker knows it (one more if the worker took the step). ``stopping``: a
        stop is under way (a second Ctrl-C), so the worker has only the stop's grace."""
        self._tag = (self._tag + 1) % (1 << 31)
        self._send(SYNC, self._tag, adam_t)
        while True:
            status, tag, _, t, _ = self._raw_reply(stopping)
            if status == SYNCED and tag == self._tag:
                self.dirty = False
                return t

    def _await(self, timeout: float, what: str, stopping: bool = False) -> None:
        """Block until a reply can be read (or the worker has ended: the read then finds the
        pipe closed). WorkerError, the worker killed, if it has not replied within ``timeout``
        seconds, or within the grace once ``should_stop()`` is true (or ``stopping``)."""
        start = time.monotonic()
        grace = max(STOP_GRACE, 3 * self._slowest)
        stop_seen = start if stopping else None
        while True:
            if self._poller is not None:
                ready = self._poller.poll(_POLL_MS)       # a signal's handler runs in here
            else:
                ready = select.select([self._in], [], [], _POLL_MS / 1000)[0]
            if ready:
                return
            now = time.monotonic()
            if stop_seen is None and self.should_stop is not None and self.should_stop():
                stop_seen = now
            if stop_seen is not None and now - stop_seen >= grace:
                self._give_up(f"{what} within {grace:g} s of the stop request")
            if now - start >= timeout:
                self._give_up(f"{what} within {timeout:g} s")

    def _give_up(self, what: str) -> None:
        pid = self._proc.pid
        try:
            self._proc.kill()            # stopped or wedged: a stopped process dies of SIGKILL too
            self._proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass
        raise WorkerError(f"the approximators' worker process (pid {pid}) did not reply {what} "
                          "(stopped or wedged?); it was killed")

    def _raw_reply(self, stopping: bool = False) -> tuple:
        timeout = max(self.reply_timeout, _SLOW_FACTOR * self._slowest,
                      _SLOW_FACTOR * (time.monotonic() - self._t_go))
        self._await(timeout, "to the update", stopping)
        data = _read(self._in, _REPLY.size)
        if len(data) < _REPLY.size:
            raise _ended(self._proc)
        return _REPLY.unpack(data)

    def _reply(self, *expected: int) -> tuple[int, float]:
        status, _, go, _, loss = self._raw_reply()
        if status not in expected or go != self._go:
            raise WorkerError(f"the approximators' worker replied {status} to go {go}, "
                              f"expected {expected} to go {self._go}")
        return status, loss

    def _send(self, cmd: int, S: int = 0, t: int = 0, lr: float = 0.0) -> None:
        # this process's BLAS threads, so that a change after the start counts there too
        try:
            os.write(self._out, _MSG.pack(cmd, S, t, lr, self._go, get_threads() or 0))
        except OSError:
            raise _ended(self._proc) from None

    def close(self) -> None:
        """Stop the worker (the shared block stays mapped here while the agent uses it)."""
        self._closer()


def _above_stdio(fd: int, close: bool = False) -> int:
    """``fd``, or a duplicate numbered 3 or more if it is 0-2 (closing ``fd`` if ``close``)."""
    if fd > 2 or fcntl is None:
        return fd
    new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 3)
    if close:
        os.close(fd)
    return new


def _shutdown(proc, fd, owner: int) -> None:
    if os.getpid() != owner:             # a forked child's copy: the worker is not its own
        return
    try:
        proc.stdin.write(_MSG.pack(QUIT, 0, 0, 0.0, 0, 0))
        proc.stdin.close()
    except (OSError, ValueError):
        pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    try:
        os.close(fd)
    except OSError:
        pass


class _TwoProcesses:
    """What the two parallel learners share: the worker's start (or the one-process fallback),
    the bookkeeping around one update's two halves, the stop, the copy and close().
    Mixed in before the learner (:class:`MADDPG` or :class:`SharedMADDPG`), whose phases it
    runs."""

    def _start_worker(self, config: TrainConfig) -> None:
        self.worker = None
        threads = get_threads()
        if config.policy_estimation and threads is not None and threads > 1:
            warnings.warn(f"this process runs {threads} BLAS threads beside the approximators' "
                          "worker process (which takes as many, so that the numbers stay the "
                          "same): call formation_np.blas_threads.set_threads(1) first for the full "
                          "speed", RuntimeWarning, stacklevel=3)
        if config.policy_estimation:
            try:
                self.worker = ApproxWorker(self)
            except (OSError, RuntimeError, ValueError) as e:
                # e.g. no shared memory or no pass_fds on this system: the same numbers, slower
                warnings.warn(f"the approximators' worker process could not start ({e}); "
                              "updating them in this process", RuntimeWarning, stacklevel=3)

    def _to_worker(self, S: int) -> bool:
        """Whether this update's approximators' part goes to the worker (else the whole update
        runs in this process, on the same arrays); if an earlier update stopped part-way, the
        worker is caught up with first."""
        if self.worker is None or S > self.worker.max_batch:
            return False
        if self.worker.owner != os.getpid():
            raise RuntimeError("this learner's worker belongs to the process that made it (this "
                               "is a fork of it): make a new learner here, or close() it first")
        if self.worker.dirty:                # an earlier update stopped part-way: catch up
            opt = self.opts["approx"]
            opt.t = self.worker.resync(opt.t)
        return True

    @contextmanager
    def _resync_on_error(self):
        """Around one update's "go" .. "done": after an error here, or a Ctrl-C anywhere, drop
        the replies still owed, so that the next update does not read this one's (a second
        Ctrl-C leaves ``dirty`` set, and the next update does it)."""
        try:
            yield
        except BaseException as e:
            if not isinstance(e, WorkerError):
                opt = self.opts["approx"]
                opt.t = self.worker.resync(opt.t, stopping=isinstance(e, KeyboardInterrupt))
            raise

    def _worker_stepped(self, loss: float, finite: bool) -> None:
        """The worker's step counted here: a non-finite loss raises NonFiniteLossError (as in
        one process, with no step taken), else Adam's count advances as the worker's did."""
        if not finite:
            self.take_step("approx", loss)
        self.opts["approx"].t += 1            # the worker took this step on the shared arrays

    def stop_when(self, should_stop) -> None:
        """``should_stop()`` (no arguments) becomes true once a stop was asked for (the train
        loop's SIGTERM / Ctrl-C flag): from then on a wait on the worker gives up after
        ``STOP_GRACE`` seconds (WorkerError) instead of its usual deadline."""
        if self.worker is not None:
            self.worker.should_stop = should_stop

    def __getstate__(self):
        # a copy (copy.deepcopy, pickle) is a learner of its own, updating in its own process
        return {**self.__dict__, "worker": None}

    def close(self) -> None:
        """Stop the worker; later updates run in this process (on the same arrays)."""
        if self.worker is not None:
            self.worker.close()
            self.worker = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ParallelMADDPG(_TwoProcesses, MADDPG):
    """:class:`MADDPG` whose approximators learn in a worker process, on the other core.

    Same constructor, same results bit for bit (``tests/test_parallel.py``); call :meth:`close`
    (or use it as a context manager) to stop the worker, after which it updates in this process.
    Without policy estimation there is nothing to hand over, and it is plain :class:`MADDPG`;
    if the worker cannot start (a system without ``pass_fds``), a RuntimeWarning says so and
    it is plain :class:`MADDPG` too. An update that raises stops part-way, as in one process,
    except for the order of the two halves: after an error in this process (a critic's or
    actor's loss gone non-finite) the approximators have taken all of their step, soft update
    included; after a non-finite approximator loss the approximators have taken no step, but
    the critics and actors have taken theirs (one process stops before them).

    The worker's Adam takes this process's ``opts["approx"].lr`` and step count with every
    update, so a learning-rate schedule works as in one process; the worker runs as many BLAS
    threads as this process (OpenBLAS's numbers depend on the count). Give this process one
    (the CLIs and ``formation_np.book.chapter`` do: ``runtime.set_threads(1)``), or the two processes'
    products take each other's cores: measured at the reference size, 1.8-2.2 ms an update
    with one thread, 3.7-4.1 ms with two. A RuntimeWarning says so when it finds more.
    """

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig,
                 rng: np.random.Generator):
        super().__init__(n_agents, obs_dim, act_dim, config, rng)
        self._start_worker(config)

    def update(self, batch) -> dict:
        """:meth:`MADDPG.update`, its phases split between the two processes (module docstring)."""
        xo, act, rew, xn, done = self.prepare(batch)
        S = xo.shape[0]
        if not self._to_worker(S):
            return super().update(batch)     # the same update in this process, on the same arrays
        io, opt, out = worker_arrays(self, S), self.opts["approx"], {}
        with self._resync_on_error():
            self.worker.go({"xo": xo, "xn": xn, "act": act}, S, opt.t, opt.lr,
                           means=self.needs_means)                        # 1. there
            # while the worker makes the means: the forward passes that read no step of this
            # update (the critics' of 3., the target actors' of 2., the actors' of 4.)
            critic_forward = self.critic_forward(xo, act)
            a_next = self.target_actions(xn)
            actor_forward = self.actor_forward(xo)
            m_next = self.worker.means(io.outputs["m_next"]) if self.needs_means else None
            y = self.target_values(xn, rew, done, a_next, m_next)         # 2. Eq. (13)
            out["critic"], out["q"] = self.critic_gradient(critic_forward, y)     # 3. Eq. (11)
            self.take_step("critics", out["critic"])
            out["actor"], a_new = self.actor_gradient(xo, act, actor_forward)  # 4. Eq. (10)
            self.take_step("actors", out["actor"])
            self.soft_updates(("actors", "critics"))   # 5. (the worker does the approximators')
            loss, finite, mean = self.worker.wait(io.outputs["mean"])
        self._worker_stepped(loss, finite)
        out = {"approx": loss, **out, "approx_error": self.approx_error(mean, a_new)}
        self.updates += 1
        return out


class ParallelSharedMADDPG(_TwoProcesses, SharedMADDPG):
    """:class:`SharedMADDPG` whose approximator learns in a worker process, on the other core:
    its fit of Eq. (12) on the S k neighbour slots and its target's means on the next ones
    (Eq. 13), the approximator's share of the update (the module docstring's split).

    Same constructor, same results bit for bit (``tests/test_parallel_shared.py``), and the
    same guarantees as :class:`ParallelMADDPG`: :meth:`close` (or a ``with`` block), the
    one-process fallback with a RuntimeWarning, every wait bounded, a resync after an update
    stopped part-way (in the same order of the two halves), this process's learning rate
    (the shared learner's ``lr_end`` schedule changes it every vector step) and Adam count sent
    with every update, one BLAS thread wanted here. ``approx_error`` reads the live actor
    before its step, as in one process: this process computes the actor's actions on the
    neighbour slots while the worker fits, the worker returns the approximator's means there.
    """

    def __init__(self, obs_dim: int, act_dim: int, k: int, config: TrainConfig,
                 rng: np.random.Generator):
        super().__init__(obs_dim, act_dim, k, config, rng)
        self._start_worker(config)

    def update(self, batch) -> dict:
        """:meth:`SharedMADDPG.update`, its phases split between the two processes."""
        b = self.prepare(batch)
        S = b.obs.shape[0]
        if not self._to_worker(S):
            return super().update(batch)     # the same update in this process, on the same arrays
        io, opt, out = worker_arrays(self, S), self.opts["approx"], {}
        with self._resync_on_error():
            self.worker.go({name: getattr(b, name) for name in io.inputs}, S, opt.t, opt.lr,
                           means=True)                                    # 1. there
            # while the worker makes the means: what reads no step of this update (the critic's
            # forward pass of 3., the target actor's of 2., the actor's of 4., and the actor on
            # the neighbour slots for approx_error)
            critic_forward = self.critic_forward(b)
            a_next = self.target_actions(b)
            actor_forward = self.actor_forward(b)
            true = self.neighbour_actions(b)
            m_next = self.worker.means(io.outputs["m_next"])
            y = self.target_values(b, a_next, m_next)                    # 2. Eq. (13)
            out["critic"], out["q"] = self.critic_gradient(critic_forward, y)     # 3. Eq. (11)
            self.take_step("critics", out["critic"])
            out["actor"] = self.actor_gradient(b, actor_forward)         # 4. Eq. (10)
            self.take_step("actors", out["actor"])
            self.soft_updates(("actors", "critics"))   # 5. (the worker does the approximator's)
            loss, finite, mean = self.worker.wait(io.outputs["mean"])
        self._worker_stepped(loss, finite)
        out = {"approx": loss, "approx_error": self.approx_error(mean, true, b), **out}
        self.updates += 1
        return out


# ---- the worker process --------------------------------------------------------------------
def serve(reply_fd: int) -> int:
    """The worker's loop (``python -m formation_np.learners.worker FD``): commands on stdin, replies on
    ``FD``. Ends at QUIT or when the main process goes (its stdin closes)."""
    keep_freed_memory()          # as the CLIs do: freed activations are reused, not re-faulted
    fin = sys.stdin.buffer.raw.fileno() if hasattr(sys.stdin.buffer, "raw") else 0
    line = b""
    while not line.endswith(b"\n"):
        part = os.read(fin, 65536)
        if not part:
            return 0
        line += part
    # from here a Ctrl-C or SIGTERM is the main process's to handle (it saves and stops; the
    # worker, in a session of its own, gets none from a terminal anyway); the worker ends when
    # the main process closes its end of the pipe
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:
        spec = json.loads(line)
        cfg = config_from_json(spec["config"])
        agent = _learner_from_spec(spec, cfg)        # its weights come from the block
    except (ValueError, KeyError, TypeError) as e:   # not a parallel learner on the other end
        print(f"python -m formation_np.learners.worker: error: not a worker's start message ({e})",
              file=sys.stderr)
        return 2
    blas = spec.get("blas_threads")
    if blas:
        set_threads(blas)
    block = mmap.mmap(spec["fd"], spec["size"])
    os.close(spec["fd"])
    views = _views(block, layout(agent), agent.actors.dtype)
    _adopt(agent, views, copy=False)
    opt = agent.opts["approx"]
    # the tests slow the worker down with this, to show the numbers do not depend on timing
    delay = float(os.environ.get("FORMATION_NP_WORKER_DELAY", "0"))
    done_go, done_t = 0, 0           # the last go taken, and Adam's step count after it
    os.write(reply_fd, b"ready")
    while True:
        msg = _read(fin, _MSG.size)
        if len(msg) < _MSG.size:
            break
        cmd, S, t, lr, go, threads = _MSG.unpack(msg)
        if cmd == SYNC:                  # after the last go: its count if it came, else theirs
            os.write(reply_fd, _REPLY.pack(SYNCED, S, go, done_t if done_go == go else t, 0.0))
            continue
        if cmd not in (GO, GO_MEANS):
            break
        if threads and threads != blas:
            set_threads(threads)
            blas = threads
        if delay:
            time.sleep(delay)
        io = worker_arrays(agent, S)
        x = {name: _part(views, name, shape) for name, shape in io.inputs.items()}
        if cmd == GO_MEANS:              # the critic targets wait for these: they come first
            m_next = agent.target_means(*(x[name] for name in io.means_args))
            views["m_next"][:m_next.size] = m_next.reshape(-1)
            os.write(reply_fd, _REPLY.pack(MEANS, 0, go, t, 0.0))
        loss, mean = agent.approx_gradient(*(x[name] for name in io.gradient_args))
        finite = math.isfinite(loss)
        opt.t, opt.lr = t, lr
        if finite:                       # (a non-finite loss takes no step, as in one process)
            agent.take_step("approx", loss)
            agent.soft_updates(("approx",))
        views["mean"][:mean.size] = mean.reshape(-1)
        done_go, done_t = go, opt.t
        os.write(reply_fd, _REPLY.pack(DONE if finite else NON_FINITE, 0, go, opt.t, loss))
    return 0


def main(argv=None) -> int:
    """``python -m formation_np.learners.worker FD``: the worker's entry point. It is started by
    :class:`ParallelMADDPG` or :class:`ParallelSharedMADDPG`, not by a user: anything but a
    writable descriptor number is one line and exit code 2."""
    argv = sys.argv[1:] if argv is None else argv
    usage = ("python -m formation_np.learners.worker: error: this module is the approximators' worker "
             "process, started by formation_np.learners.worker's learners (train with --set "
             "processes=2), not a command")
    if len(argv) != 1 or not argv[0].isdigit():
        print(usage, file=sys.stderr)
        return 2
    fd = int(argv[0])
    try:
        mode = os.fstat(fd).st_mode
    except (OSError, OverflowError):
        print(f"{usage}: {argv[0]} is not an open descriptor", file=sys.stderr)
        return 2
    # the learner passes a pipe numbered 3 or more, and its commands on a pipe as stdin: with a
    # terminal there the worker would wait for ever for a start message, deaf to Ctrl-C
    try:
        stdin_pipe = stat.S_ISFIFO(os.fstat(0).st_mode)
    except OSError:
        stdin_pipe = False
    if fd <= 2 or not stat.S_ISFIFO(mode) or not stdin_pipe:
        print(f"{usage}: it needs the learner's pipes (a reply pipe numbered 3 or more, "
              "commands on a piped stdin)", file=sys.stderr)
        return 2
    try:
        return serve(fd)
    except BrokenPipeError:              # the main process has gone: nothing to tell it
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
