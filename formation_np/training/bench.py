"""Speed of the pieces that training spends its time in: ``python -m formation_np.bench [--json] [--quick]``.

Measures, as median / p10 / p90 over many repetitions after a warm-up:

(a) one full update step of all agents (approximators, critic targets, critics, actors, soft
    updates, minibatch sampling included) at the reference size (N = 4, observation
    12, batch 130, 2 x 64 hidden, float32: the size the PyTorch reference scripts of
    benchmarks/README.md time) and at the shipped configuration's size, each as training runs
    it (two processes: :mod:`formation_np.learners.worker`) and in one process (``..._one_process``);
(b) one environment step for B = 1 and B = 256 environments (unicycle, 4 substeps, resets of
    the ended environments included);
(c) end-to-end training throughput: environment transitions per second of the training loop,
    updates included, at the shipped configuration, both ways, and the shares of the loop's
    time in the updates and in the environment.

(d) the update against the GEMM floor (:func:`floor_plan`, the 244 matrix products an update
    needs and nothing else), in alternating blocks in one process: ``update_over_floor``
    is the ratio of their medians, robust to the machine's drift.

``--learner L --agents N [--processes P]`` times only learner L's update at N robots (one process,
or with the approximators' worker for P = 2) and its ratio to that learner's GEMM floor
(:func:`floor_plan`; :func:`shared_floor_plan` for the shared learner), timed as in (d).

``--phases`` times only the update at the reference size, stage by stage (sampling, approximators,
their clipping + Adam, critic targets, critics, ..., soft updates), by timing the learner's stage
methods (:data:`STAGES`) from outside.

One difference from the PyTorch reference scripts (benchmarks/README.md): this project samples one minibatch for all agents (the
same S transitions train every agent), the reference draws one per agent; the FLOPs are the same.
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from formation_np import cli
from formation_np.config import LEARNERS, EnvConfig, preset
from formation_np.world.env import FormationEnv
from formation_np.learners import learner_name
from formation_np.learners.maddpg import MADDPG
from formation_np.learners.worker import ParallelMADDPG, ParallelSharedMADDPG
from formation_np.ml.replay import ReplayBuffer

REFERENCE = {"obs_dim": 12, "batch": 130, "hidden": (64, 64)}


def _stats(seconds, scale: float = 1e3) -> dict:
    a = np.asarray(seconds) * scale
    return {"median": float(np.median(a)), "p10": float(np.percentile(a, 10)),
            "p90": float(np.percentile(a, 90))}


def _update_setup(obs_dim: int, batch: int, hidden, dtype, seed: int, processes: int = 1):
    """A 4-agent learner and a 100,000-transition buffer of random data; with ``processes=2``
    the learner of training, :class:`~formation_np.learners.worker.ParallelMADDPG` (close it after)."""
    rng = np.random.default_rng(seed)
    cfg = preset("unicycle").replace(batch_size=batch, hidden=tuple(hidden), dtype=dtype,
                                     processes=processes)
    N, A = 4, 2
    agent = (ParallelMADDPG if processes == 2 else MADDPG)(N, obs_dim, A, cfg, rng)
    buf = ReplayBuffer(100_000, N, obs_dim, A, np.dtype(dtype))
    for _ in range(10):
        buf.add(rng.standard_normal((10_000, N, obs_dim)), rng.uniform(-1, 1, (10_000, N, A)),
                -rng.random((10_000, N)), rng.standard_normal((10_000, N, obs_dim)),
                (rng.random((10_000, N)) < 0.01).astype(float))
    return agent, buf, rng


def _close(agent) -> None:
    if isinstance(agent, (ParallelMADDPG, ParallelSharedMADDPG)):
        agent.close()


def time_update(obs_dim: int, batch: int, hidden, steps: int, warmup: int = 100, dtype="float32",
                seed: int = 0, processes: int = 1) -> dict:
    """ms per full update of 4 agents, from a 100,000-transition buffer of random data, in one
    process or with the approximators' worker (``processes=2``, as training runs it). The first
    ~100 updates of a process run 5-10 % slower (measured), hence the warm-up."""
    agent, buf, rng = _update_setup(obs_dim, batch, hidden, dtype, seed, processes)
    try:
        return _stats(_update_times(agent, buf, batch, rng, steps, warmup))
    finally:
        _close(agent)


def _update_times(agent, buf, batch: int, rng, steps: int, warmup: int) -> list:
    """Seconds of each of ``steps`` updates on fresh minibatches (sampling included), after
    ``warmup`` untimed ones."""
    for _ in range(warmup):
        agent.update(buf.sample(batch, rng))
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        agent.update(buf.sample(batch, rng))
        times.append(time.perf_counter() - t0)
    return times


#: the phases of MADDPG.update, as (method, stage): bench wraps these methods of one learner to
#: time them (the algorithm's code carries no profiling hooks); a stage may span several
#: phases, and take_step is named by its network (STEP_NAMES)
STAGES = (("approx_gradient", "approximators"), ("target_actions", "critic_targets"),
          ("target_means", "critic_targets"), ("target_values", "critic_targets"),
          ("critic_forward", "critics"), ("critic_gradient", "critics"),
          ("actor_forward", "actors"), ("actor_gradient", "actors"),
          ("soft_updates", "soft_updates"))
STEP_NAMES = {"approx": "adam_approximators", "critics": "adam_critics", "actors": "adam_actors"}


def time_phases(obs_dim: int, batch: int, hidden, steps: int, dtype="float32", seed: int = 0) -> dict:
    """us per stage of an update (sampling, approximators, their clipping + Adam, critic targets,
    ... soft updates), median over ``steps`` updates. Each stage method of the learner is
    wrapped, on this one instance, by a timer; the glue between them (the batch's checks, the
    ones column, the approximators' error report) is not counted."""
    agent, buf, rng = _update_setup(obs_dim, batch, hidden, dtype, seed)
    times: dict = {}
    record = [False]
    now: dict = {}               # this update's seconds per stage (a stage may span phases)

    def timed(fn, name_of):
        def wrapper(*args):
            t0 = time.perf_counter()
            result = fn(*args)
            name = name_of(args)
            now[name] = now.get(name, 0.0) + time.perf_counter() - t0
            return result
        return wrapper

    for method, name in STAGES:
        setattr(agent, method, timed(getattr(agent, method), lambda args, name=name: name))
    agent.take_step = timed(agent.take_step, lambda args: STEP_NAMES[args[0]])
    for k in range(steps + 20):
        record[0] = k >= 20
        now.clear()
        t0 = time.perf_counter()
        b = buf.sample(batch, rng)
        if record[0]:
            times.setdefault("sampling", []).append(time.perf_counter() - t0)
        agent.update(b)
        if record[0]:
            for name, sec in now.items():
                times.setdefault(name, []).append(sec)
    order = ["sampling", "approximators", "adam_approximators", "critic_targets", "critics",
             "adam_critics", "actors", "adam_actors", "soft_updates"]
    return {stage: float(np.median(times[stage])) * 1e6 for stage in order if stage in times}


class _Floor:
    """The builder of a GEMM floor: the products ``[(A, B, C), ...]`` (C the preallocated output
    of A @ B, for the plain ``a @ b`` of the timing) of networks of three layers, and their
    FLOP count."""

    def __init__(self, dtype, seed: int):
        self.rng, self.dt = np.random.default_rng(seed), np.dtype(dtype)
        self.ops, self.flops = [], 0

    def arr(self, *shape):
        return (self.rng.standard_normal(shape) * 0.1).astype(self.dt)

    def gemm(self, a, b):
        self.ops.append((a, b, np.empty((a.shape[0], b.shape[1]), self.dt)))
        self.flops += 2 * a.shape[0] * a.shape[1] * b.shape[1]

    def net(self, widths):
        """Weights of a network of widths (in, h, h, out): (W, widths)."""
        return [self.arr(widths[l], widths[l + 1]) for l in range(3)], widths

    def forward(self, W, d, rows: int):
        h = [self.arr(rows, w) for w in d]
        for l in range(3):
            self.gemm(h[l], W[l])
        return h

    def backward(self, W, h, d, rows: int, weight_grads=True, first_rows=None):
        """The weight gradients (if ``weight_grads``) and the input gradients of the hidden
        layers; of the input itself only the rows ``first_rows`` of W_0 (if given)."""
        g = [self.arr(rows, w) for w in d]
        for l in (2, 1, 0):
            if weight_grads:
                self.gemm(h[l].T, g[l + 1])
            if l > 0:
                self.gemm(g[l + 1], W[l].T)
            elif first_rows is not None:
                self.gemm(g[1], W[0][first_rows].T)


def floor_plan(dtype="float32", seed: int = 0, n_agents: int = 4, obs: int = 12, act: int = 2,
               hidden: int = 64, batch: int = 130):
    """The matrix products one update needs and nothing else: the GEMM floor of
    the reference script ``numpy_floor.py`` (benchmarks/README.md) rebuilt here (same 244 products, 122.5 MFLOP at the reference
    size), so that it can be timed interleaved with our update in one process.

    Per agent: 3 approximators forward (3 each) and backward (3 weight and 2 input gradients);
    target approximators, target actor and target critic forward; the critic forward and
    backward; the actor forward, the critic forward again, the critic's input gradients (the last
    one only for the a_i rows) and the actor's backward. Returns ``[(A, B, C), ...]`` with C the
    preallocated output of A @ B, and the FLOP count."""
    f = _Floor(dtype, seed)
    crit_in = n_agents * (obs + act)
    dims = {"actor": (obs, hidden, hidden, act), "critic": (crit_in, hidden, hidden, 1),
            "approx": (obs, hidden, hidden, 2 * act)}
    for i in range(n_agents):
        for _ in range(n_agents - 1):                                      # (a) approximators
            W, d = f.net(dims["approx"])
            f.backward(W, f.forward(W, d, batch), d, batch)
        for _ in range(n_agents - 1):                                      # (b) critic target
            f.forward(*f.net(dims["approx"]), batch)
        f.forward(*f.net(dims["actor"]), batch)
        f.forward(*f.net(dims["critic"]), batch)
        W, d = f.net(dims["critic"])                                       # (c) critic
        f.backward(W, f.forward(W, d, batch), d, batch)
        Wa, da = f.net(dims["actor"])                                      # (d) actor
        ha = f.forward(Wa, da, batch)
        col = n_agents * obs + act * i
        f.backward(W, f.forward(W, d, batch), d, batch, weight_grads=False,
                   first_rows=slice(col, col + act))
        f.backward(Wa, ha, da, batch)
    return f.ops, f.flops


def shared_floor_plan(dtype="float32", seed: int = 0, obs: int = 25, act: int = 2, k: int = 3,
                      hidden: int = 64, batch: int = 1024):
    """The GEMM floor of one update of the shared learner (:mod:`formation_np.learners.parameter_sharing`), as
    :func:`floor_plan` is the per-agent learner's: its products and nothing else, on S =
    ``batch`` robot-transitions and their S k neighbour slots. The approximator forward and
    backward on the S k slots (Eq. 12); the target approximator on the S k next slots, the
    target actor and target critic on S (Eq. 13); the critic forward and backward (Eq. 11);
    the actor forward, the critic forward again, its input gradient for the a_i columns only,
    the actor's backward (Eq. 10). The diagnostic ``approx_error`` (the actor on 256 slots) is
    not counted. Critic input D = (k + 1)(O + A) + k. Returns (products, FLOP count)."""
    f = _Floor(dtype, seed)
    nbr = batch * k
    actor, approx = (obs, hidden, hidden, act), (obs, hidden, hidden, 2 * act)
    critic = ((k + 1) * (obs + act) + k, hidden, hidden, 1)
    W, d = f.net(approx)                                                   # (a) approximator
    f.backward(W, f.forward(W, d, nbr), d, nbr)
    f.forward(*f.net(approx), nbr)                                         # (b) critic target
    f.forward(*f.net(actor), batch)
    f.forward(*f.net(critic), batch)
    W, d = f.net(critic)                                                   # (c) critic
    f.backward(W, f.forward(W, d, batch), d, batch)
    Wa, da = f.net(actor)                                                  # (d) actor
    ha = f.forward(Wa, da, batch)
    f.backward(W, f.forward(W, d, batch), d, batch, weight_grads=False,
               first_rows=slice(obs, obs + act))
    f.backward(Wa, ha, da, batch)
    return f.ops, f.flops


def _interleaved(run_update, run_floor, steps: int, block: int) -> dict:
    """``run_update`` and ``run_floor`` timed in alternating blocks of ``block`` repetitions,
    one block each to warm up: both medians (ms) and their ratio."""
    times = {"update": [], "floor": []}
    for k in range(2 * (steps // block) + 2):
        name, fn = ("update", run_update) if k % 2 == 0 else ("floor", run_floor)
        for _ in range(block):
            t0 = time.perf_counter()
            fn()
            if k >= 2:
                times[name].append(time.perf_counter() - t0)
    u, f = (float(np.median(times[n])) * 1e3 for n in ("update", "floor"))
    return {"update_ms": u, "floor_ms": f, "ratio": u / f}


def time_vs_floor(steps: int, block: int = 10, seed: int = 0, processes: int = 1) -> dict:
    """Our update at the reference size and the GEMM floor, timed in alternating blocks of
    ``block`` repetitions in one process, so that the machine's drift hits both alike.
    Returns both medians (ms) and their ratio."""
    agent, buf, rng = _update_setup(REFERENCE["obs_dim"], REFERENCE["batch"], REFERENCE["hidden"],
                                    "float32", seed, processes)
    ops, _ = floor_plan()
    try:
        return _interleaved(lambda: agent.update(buf.sample(REFERENCE["batch"], rng)),
                            lambda: [a @ b for a, b, _ in ops], steps, block)   # plain a @ b
    finally:
        _close(agent)


def time_env(B: int, steps: int, seed: int = 0) -> dict:
    """us per environment step of B unicycle environments under random actions; the
    environments whose episode ended (about 3.5 % a step: random actions collide) are reset
    inside the timed step, as the training loop does."""
    rng = np.random.default_rng(seed)
    env = FormationEnv(config=EnvConfig(robot="unicycle"), n_envs=B)
    env.reset(rng)
    acts = rng.uniform(-1, 1, (64, B, env.N, 2))
    times = []
    for k in range(steps + 10):
        t0 = time.perf_counter()
        _, _, _, ended, _ = env.step(acts[k % 64])
        if ended.any():
            env.reset(rng, mask=ended)
        if k >= 10:
            times.append(time.perf_counter() - t0)
    return _stats(times, 1e6)


def train_throughput(transitions: int, seed: int = 0, processes: int | None = None) -> dict:
    """The training loop of the unicycle preset (no evaluation), ``processes`` as given or the
    preset's: environment transitions per second, updates included ("per_s"), and the shares of
    the loop's time spent in the updates ("update_share") and in environment steps and resets
    ("env_share"), measured by timers put around those methods for the run."""
    from formation_np.training.harness import train
    cfg = preset("unicycle")
    cfg = cfg.replace(total_transitions=cfg.warmup + transitions, eval_every=10**9,
                      processes=cfg.processes if processes is None else processes)
    spent = {"update": 0.0, "env": 0.0}
    timed = [(MADDPG, "update", "update"), (ParallelMADDPG, "update", "update"),
             (FormationEnv, "step", "env"), (FormationEnv, "reset", "env")]
    saved = [(cls, name, cls.__dict__[name]) for cls, name, _ in timed]
    for cls, name, kind in timed:
        setattr(cls, name, _timer(cls.__dict__[name], spent, kind))
    try:
        t0 = time.perf_counter()
        train(cfg.replace(total_transitions=cfg.warmup), seed=seed, progress=lambda s: None)
        warm, warm_env = time.perf_counter() - t0, spent["env"]
        t0 = time.perf_counter()
        train(cfg, seed=seed, progress=lambda s: None)
        total = time.perf_counter() - t0
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)
    # subtract the warm-up phase (random actions, no updates), timed separately
    loop = max(total - warm, 1e-9)
    return {"per_s": transitions / loop, "update_share": spent["update"] / loop,
            "env_share": (spent["env"] - 2 * warm_env) / loop}


def _timer(fn, spent: dict, kind: str):
    def timed(*args, **kwargs):
        if spent.get("busy"):                 # ParallelMADDPG.update calling MADDPG.update
            return fn(*args, **kwargs)
        spent["busy"] = True
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[kind] += time.perf_counter() - t0
            spent["busy"] = False
    return timed


def time_learner(learner: str, n_agents: int, steps: int, warmup: int = 30, seed: int = 0,
                 processes: int = 1, floor: bool = False) -> dict:
    """ms per update of ``learner`` (a name of :mod:`formation_np.learners`) for N =
    ``n_agents`` unicycles, at the learner's reference configuration (float32, 2 x 64 hidden),
    in one process or with the approximators' worker (``processes=2``,
    :mod:`formation_np.learners.worker`). Both built-in learners see the same data per update: S = 256
    joint transitions for the per-agent learner (every agent trains on them: 256 N
    robot-samples), 256 N robot-transitions for the shared one (its minibatch is of robots),
    drawn from a replay filled by 60 steps of random actions in 64 worlds of N robots (so the
    shared learner's neighbour masks are real). With ``floor``, then the update against its
    one-thread GEMM floor (:data:`FLOOR_PLANS`), ``steps`` of each timed in alternating blocks
    as :func:`time_vs_floor` does. Returns the medians and the sizes."""
    from formation_np import learners
    learner = learners.learner_name(learner)             # (the old name "maddpg" too)
    spec = learners.get(learner)
    if spec.reference_config is None or spec.reference_memory is None:
        raise ValueError(f"--learner {learner}: the learner has no reference configuration to time")
    rng = np.random.default_rng(seed)
    cli.check_memory(spec.reference_memory(n_agents),
                     f"--learner {learner} --agents {n_agents} (its learner and a replay of random data)")
    cfg = spec.reference_config(n_agents).replace(n_envs=64, processes=processes)
    world = spec.world(cfg, _n_robot_scenario(n_agents), seed)
    cfg = cfg.replace(buffer_size=60 * world.rows_per_step)              # the 60 steps below
    agent = spec.learner(world, cfg, rng)
    try:
        buf = spec.replay(world, cfg)
        obs = world.reset(rng)
        for _ in range(60):
            a = rng.uniform(-1, 1, world.action_shape)
            o2, r, term, ended, info = world.step(a, rng)
            buf.store(obs, a, r, o2, term, info)
            obs = world.reset(rng, mask=ended) if ended.any() else o2
        batch, O = cfg.batch_size, world.obs_dim
        st = _stats(_update_times(agent, buf, batch, rng, steps, warmup))
        out = {"learner": learner, "agents": n_agents, "update_ms_median": st["median"],
               "update_ms_p10": st["p10"], "update_ms_p90": st["p90"], "batch": batch,
               "obs_dim": O, "processes": processes, "repetitions": steps}
        if floor and learner in FLOOR_PLANS:
            ops, flops = FLOOR_PLANS[learner](n_agents, O, cfg, batch)
            vs = _interleaved(lambda: agent.update(buf.sample(batch, rng)),
                              lambda: [a @ b for a, b, _ in ops], steps, min(10, steps))
            out.update(floor_ms_median=vs["floor_ms"], floor_mflop=flops / 1e6,
                       update_ms_median_vs_floor=vs["update_ms"], update_over_floor=vs["ratio"])
        return out
    finally:
        _close(agent)


#: learner name -> (n_agents, obs_dim, config, batch) -> (the update's matrix products, flops):
#: the one-thread GEMM floor a learner's update is measured against
FLOOR_PLANS = {
    "per_agent": lambda n, O, cfg, batch: floor_plan(n_agents=n, obs=O, hidden=cfg.hidden[0], batch=batch),
    "shared": lambda n, O, cfg, batch: shared_floor_plan(obs=O, k=cfg.env.k_nearest,
                                                         hidden=cfg.hidden[0], batch=batch),
}


def _n_robot_scenario(n: int):
    """N robots on a circle around their targets on a smaller one (any valid start will do)."""
    from formation_np.world.scenario import Scenario
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    return Scenario(initial_positions=3.0 * ring * max(1.0, n / 6), offsets=1.5 * ring * max(1.0, n / 6))


@cli.one_line_errors("python -m formation_np.bench")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m formation_np.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a rough number in seconds)")
    ap.add_argument("--blas-threads", type=cli.blas_threads, default=None, help="BLAS threads (default as in training: 1)")
    ap.add_argument("--phases", action="store_true",
                    help="only the update at the reference size, stage by stage (us, medians; in one process)")
    ap.add_argument("--learner", default=None, choices=LEARNERS, type=learner_name,
                    help="only the update of this learner at --agents robots, and its ratio to "
                         "the GEMM floor")
    ap.add_argument("--processes", type=int, choices=(1, 2), default=None,
                    help="for --learner: 1 (default) or 2, the approximators in a worker process")
    ap.add_argument("--agents", type=cli.int_in(2, 64), default=None,
                    help="N robots (2..64) for --learner (default 4); given alone, it times the "
                         "per-agent learner's update at N robots")
    args = ap.parse_args(argv)
    if args.phases and (args.learner or args.agents) is not None:
        ap.error("--phases times the reference size; it does not go with --learner or --agents")
    if args.processes is not None and args.learner is None and args.agents is None:
        ap.error("--processes goes with --learner (the full run times both ways already)")
    from formation_np.blas_threads import cli_default, get_threads
    cli_default(args.blas_threads)
    if args.learner is not None or args.agents is not None:      # --agents alone: per_agent's
        n = 4 if args.agents is None else args.agents
        out = time_learner(args.learner or "per_agent", n, 40 if args.quick else 200,
                           processes=args.processes or 1, floor=True)
        cli.print_report({**out, "blas_threads": get_threads()}, args.json)
        return 0
    if args.phases:
        ph = time_phases(REFERENCE["obs_dim"], REFERENCE["batch"], REFERENCE["hidden"],
                         60 if args.quick else 700)
        total = sum(ph.values())
        if args.json:
            cli.print_report({**{f"{k}_us": v for k, v in ph.items()}, "total_us": total}, True)
        else:
            for k, v in ph.items():
                print(f"  {k:20s} {v:8.1f} us  {100 * v / total:5.1f} %")
            print(f"  {'total':20s} {total:8.1f} us")
        return 0
    n_up = 60 if args.quick else 300
    n_env = 200 if args.quick else 2000
    shipped = preset("unicycle")
    ship_obs = FormationEnv(config=shipped.env).obs_dim
    say = (lambda *a: None) if args.json else print
    procs = shipped.processes
    say(f"timing the update step at the reference size ({procs} processes, as training runs it) ...")
    ref = time_update(REFERENCE["obs_dim"], REFERENCE["batch"], REFERENCE["hidden"], n_up, processes=procs)
    say(f"  {ref['median']:.2f} ms (p10 {ref['p10']:.2f}, p90 {ref['p90']:.2f})")
    say("... and in one process ...")
    ref1 = time_update(REFERENCE["obs_dim"], REFERENCE["batch"], REFERENCE["hidden"], n_up)
    say(f"  {ref1['median']:.2f} ms")
    say("timing the update against the GEMM floor, interleaved ...")
    vs = time_vs_floor(n_up, processes=procs)
    say(f"  update {vs['update_ms']:.2f} ms, floor {vs['floor_ms']:.2f} ms: {vs['ratio']:.2f}x the floor")
    say("timing the update step at the shipped size (both ways) ...")
    ship = time_update(ship_obs, shipped.batch_size, shipped.hidden, n_up, dtype=shipped.dtype,
                       processes=procs)
    ship1 = time_update(ship_obs, shipped.batch_size, shipped.hidden, n_up, dtype=shipped.dtype)
    say(f"  {ship['median']:.2f} ms; one process {ship1['median']:.2f} ms")
    say("timing environment steps ...")
    e1, e256 = time_env(1, n_env), time_env(256, max(n_env // 4, 50))
    say(f"  B=1: {e1['median']:.1f} us; B=256: {e256['median']:.0f} us a step")
    say("timing end-to-end training (both ways) ...")
    n_train = 4_000 if args.quick else 20_000
    thr, thr1 = train_throughput(n_train), train_throughput(n_train, processes=1)
    say(f"  {thr['per_s']:.0f} transitions/s ({100 * thr['update_share']:.0f} % in updates, "
        f"{100 * thr['env_share']:.0f} % in environment steps); one process {thr1['per_s']:.0f}")
    out = {
        "update_ms_median": ref["median"], "update_ms_p10": ref["p10"], "update_ms_p90": ref["p90"],
        "update_ms_median_one_process": ref1["median"],
        "update_reference": {**REFERENCE, "hidden": list(REFERENCE["hidden"]), "dtype": "float32", "n_agents": 4},
        "floor_ms_median": vs["floor_ms"], "update_ms_median_vs_floor": vs["update_ms"],
        "update_over_floor": vs["ratio"],
        "update_ms_median_shipped": ship["median"], "update_ms_p10_shipped": ship["p10"],
        "update_ms_p90_shipped": ship["p90"], "update_ms_median_shipped_one_process": ship1["median"],
        "obs_dim": ship_obs, "hidden": list(shipped.hidden), "batch": shipped.batch_size, "dtype": shipped.dtype,
        "env_step_us_b1": e1["median"], "env_step_us_b256": e256["median"],
        "env_agent_steps_per_s_b256": 256 * 4 / (e256["median"] * 1e-6),
        "train_env_steps_per_s": thr["per_s"], "train_env_steps_per_s_one_process": thr1["per_s"],
        "train_update_share": thr["update_share"], "train_env_share": thr["env_share"],
        "processes": procs,
        "updates_per_vector_step": shipped.updates_per_step, "n_envs": shipped.n_envs,
        "repetitions": {"update": n_up, "env_b1": n_env},
        "blas_threads": get_threads(), "numpy": np.__version__, "python": platform.python_version(),
    }
    cli.print_report(out, args.json)
    return 0
