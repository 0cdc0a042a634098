"""The approximators' update on the second core: one worker process over shared memory.

Why it can run beside the rest of an update (the steps of :mod:`formation_np.maddpg`'s
docstring, :meth:`~formation_np.maddpg.MADDPG.update`):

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

The worker is a fresh ``python -m formation_np.parallel`` process (not a fork: safe beside
threads, in notebooks, on macOS, and in scripts without an ``if __name__ == "__main__"`` guard).
It builds its own :class:`MADDPG` and points its approximators, their targets and their Adam
moments at the shared block: an unnamed file in /dev/shm that both processes ``mmap``, every
array a NumPy view into it. The minibatch and the results pass through the same block; the
messages, which say *when* something is ready, are a few numbers packed with ``struct`` on the
worker's stdin and on a pipe of its own: a command with the batch size, Adam's step count and
learning rate, the number of the go and the BLAS thread count; a reply with its status, the
go's number and the loss. After an update stopped part-way (an error, a Ctrl-C), a SYNC
message drops whatever replies are left, so the next update cannot read them.

No wait on the worker is without a bound: the start waits at most ``START_TIMEOUT``, a reply at
most ``REPLY_TIMEOUT`` (or longer in proportion to the slowest update so far, for a very large
network), and once a stop was asked for (SIGTERM or Ctrl-C: :meth:`ParallelMADDPG.stop_when`)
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

import numpy as np

from formation_np.checkpoint import config_from_json, config_to_json
from formation_np.config import TrainConfig
from formation_np.maddpg import MADDPG, network_sizes
from formation_np.runtime import get_threads, keep_freed_memory, set_threads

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


def layout(n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig) -> dict:
    """The shared block's arrays: name -> (shape, offset in bytes); and "size" in bytes.

    The per-batch arrays are sized for ``config.batch_size``; a smaller batch uses their start.
    """
    N, O, A, S = n_agents, obs_dim, act_dim, config.batch_size
    widths, K = network_sizes(N, O, A, config)["approx"]
    P = sum(i * o + o for i, o in zip(widths[:-1], widths[1:]))
    shapes = {"approx.params": (K, P), "approx.target": (K, P), "approx.M": (K, P),
              "approx.V": (K, P), "xo": (S * N * (O + 1),), "xn": (S * N * (O + 1),),
              "act": (S * N * A,), "mean": (K * A * S,), "m_next": (K * S * A,)}
    item = np.dtype(config.dtype).itemsize
    out, off = {}, 0
    for name, shape in shapes.items():
        out[name] = (shape, off)
        off += -(-math.prod(shape) * item // _ALIGN) * _ALIGN
    out["size"] = off
    return out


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
        shared memory; the agent keeps reading and writing them as before)
    """

    def __init__(self, agent: MADDPG):
        cfg = agent.config
        self.max_batch = cfg.batch_size
        lay = layout(agent.N, agent.O, agent.A, cfg)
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

    def _start(self, agent: MADDPG, block_fd: int, size: int) -> None:
        self.owner = os.getpid()
        self._go = self._tag = 0                 # the last go's number, the last SYNC's tag
        self.dirty = False                       # a go whose replies may still be in the pipe
        self.reply_timeout = REPLY_TIMEOUT       # see the module docstring
        self.should_stop = None                  # a callable: True once a stop was asked for
        self._slowest = 0.0                      # seconds, the slowest update so far (go to DONE)
        self._t_go = time.monotonic()
        spec = {"fd": block_fd, "size": size, "n_agents": agent.N, "obs_dim": agent.O,
                "act_dim": agent.A, "config": config_to_json(agent.config),
                "blas_threads": get_threads()}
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
                [sys.executable, "-m", "formation_np.parallel", str(reply_w)],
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

    def go(self, xo: np.ndarray, xn: np.ndarray, act: np.ndarray, adam_t: int, lr: float,
           means: bool) -> None:
        """Start the approximators' part: xo, xn (S, N, O + 1) with their ones column, act
        (S, N, A); Adam's step count before the step and its learning rate (this process's
        optimiser's, so that a change to it counts); ``means``: compute the target
        approximators' means first (:meth:`means`)."""
        S = xo.shape[0]
        for name, x in (("xo", xo), ("xn", xn), ("act", act)):
            self.views[name][:x.size] = x.reshape(-1)
        self.dirty = True                # until its last reply is read: see resync()
        self._go += 1
        self._t_go = time.monotonic()
        self._send(GO_MEANS if means else GO, S, adam_t, lr)

    def means(self, S: int, K: int, A: int) -> np.ndarray:
        """Wait for the target approximators' means, (K, S, A) as ``MADDPG.target_means``
        gives them (a view of the shared block)."""
        self._reply(MEANS)
        return self.views["m_next"][:K * S * A].reshape(K, S, A)

    def wait(self, S: int, K: int, A: int) -> tuple[float, bool, np.ndarray]:
        """Wait for the end of the approximators' part: (loss, finite, their mean actions
        (K, A, S), a view of the shared block)."""
        status, loss = self._reply(DONE, NON_FINITE)
        self.dirty = False
        self._slowest = max(self._slowest, time.monotonic() - self._t_go)
        return loss, status == DONE, self.views["mean"][:K * A * S].reshape(K, A, S)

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


class ParallelMADDPG(MADDPG):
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
    (the CLIs and ``formation_np.book`` do: ``runtime.set_threads(1)``), or the two processes'
    products take each other's cores: measured at the reference size, 1.8-2.2 ms an update
    with one thread, 3.7-4.1 ms with two. A RuntimeWarning says so when it finds more.
    """

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig,
                 rng: np.random.Generator):
        super().__init__(n_agents, obs_dim, act_dim, config, rng)
        self.worker = None
        threads = get_threads()
        if config.policy_estimation and threads is not None and threads > 1:
            warnings.warn(f"this process runs {threads} BLAS threads beside the approximators' "
                          "worker process (which takes as many, so that the numbers stay the "
                          "same): call formation_np.runtime.set_threads(1) first for the full "
                          "speed", RuntimeWarning, stacklevel=2)
        if config.policy_estimation:
            try:
                self.worker = ApproxWorker(self)
            except (OSError, RuntimeError, ValueError) as e:
                # e.g. no shared memory or no pass_fds on this system: the same numbers, slower
                warnings.warn(f"the approximators' worker process could not start ({e}); "
                              "updating them in this process", RuntimeWarning, stacklevel=2)

    def update(self, batch) -> dict:
        """:meth:`MADDPG.update`, its phases split between the two processes (module docstring)."""
        xo, act, rew, xn, done = self.prepare(batch)
        S = xo.shape[0]
        if self.worker is None or S > self.worker.max_batch:
            return super().update(batch)     # the same update in this process, on the same arrays
        if self.worker.owner != os.getpid():
            raise RuntimeError("this learner's worker belongs to the process that made it (this "
                               "is a fork of it): make a new learner here, or close() it first")
        opt, K = self.opts["approx"], self.approx.K
        if self.worker.dirty:                # an earlier update stopped part-way: catch up
            opt.t = self.worker.resync(opt.t)
        out = {}
        try:
            self.worker.go(xo, xn, act, opt.t, opt.lr, means=self.needs_means)   # 1. there
            # while the worker makes the means: the forward passes that read no step of this
            # update (the critics' of 3., the target actors' of 2., the actors' of 4.)
            critic_forward = self.critic_forward(xo, act)
            a_next = self.target_actions(xn)
            actor_forward = self.actor_forward(xo)
            m_next = self.worker.means(S, K, self.A) if self.needs_means else None
            y = self.target_values(xn, rew, done, a_next, m_next)         # 2. Eq. (13)
            out["critic"], out["q"] = self.critic_gradient(critic_forward, y)     # 3. Eq. (11)
            self.take_step("critics", out["critic"])
            out["actor"], a_new = self.actor_gradient(xo, act, actor_forward)  # 4. Eq. (10)
            self.take_step("actors", out["actor"])
            self.soft_updates(("actors", "critics"))   # 5. (the worker does the approximators')
            loss, finite, mean = self.worker.wait(S, K, self.A)
        except BaseException as e:
            # an error here, or a Ctrl-C anywhere: drop the replies still owed, so that the next
            # update does not read this one's (a second Ctrl-C leaves ``dirty`` set, and the
            # next update does it)
            if not isinstance(e, WorkerError):
                opt.t = self.worker.resync(opt.t, stopping=isinstance(e, KeyboardInterrupt))
            raise
        if not finite:
            self.take_step("approx", loss)    # raises NonFiniteLossError, as in one process
        opt.t += 1                            # the worker took this step on the shared arrays
        out = {"approx": loss, **out, "approx_error": self.approx_error(mean, a_new)}
        self.updates += 1
        return out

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


# ---- the worker process --------------------------------------------------------------------
def serve(reply_fd: int) -> int:
    """The worker's loop (``python -m formation_np.parallel FD``): commands on stdin, replies on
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
        N, O, A = spec["n_agents"], spec["obs_dim"], spec["act_dim"]
    except (ValueError, KeyError, TypeError) as e:   # not a ParallelMADDPG on the other end
        print(f"python -m formation_np.parallel: error: not a worker's start message ({e})",
              file=sys.stderr)
        return 2
    blas = spec.get("blas_threads")
    if blas:
        set_threads(blas)
    block = mmap.mmap(spec["fd"], spec["size"])
    os.close(spec["fd"])
    agent = MADDPG(N, O, A, cfg, np.random.default_rng(0))   # its weights come from the block
    views = _views(block, layout(N, O, A, cfg), agent.actors.dtype)
    _adopt(agent, views, copy=False)
    opt, K = agent.opts["approx"], agent.approx.K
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
        shape = (S, N, O + 1)
        xo, xn = (views[k][:S * N * (O + 1)].reshape(shape) for k in ("xo", "xn"))
        act = views["act"][:S * N * A].reshape(S, N, A)
        if cmd == GO_MEANS:              # the critic targets wait for these: they come first
            views["m_next"][:K * S * A] = agent.target_means(xn).reshape(-1)
            os.write(reply_fd, _REPLY.pack(MEANS, 0, go, t, 0.0))
        loss, mean = agent.approx_gradient(xo, act)
        finite = math.isfinite(loss)
        opt.t, opt.lr = t, lr
        if finite:                       # (a non-finite loss takes no step, as in one process)
            agent.take_step("approx", loss)
            agent.soft_updates(("approx",))
        views["mean"][:K * A * S] = mean.reshape(-1)
        done_go, done_t = go, opt.t
        os.write(reply_fd, _REPLY.pack(DONE if finite else NON_FINITE, 0, go, opt.t, loss))
    return 0


def main(argv=None) -> int:
    """``python -m formation_np.parallel FD``: the worker's entry point. It is started by
    :class:`ParallelMADDPG`, not by a user: anything but a writable descriptor number is one
    line and exit code 2."""
    argv = sys.argv[1:] if argv is None else argv
    usage = ("python -m formation_np.parallel: error: this module is the approximators' worker "
             "process, started by formation_np.parallel.ParallelMADDPG (train with --set "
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
