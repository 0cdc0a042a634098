"""Widening a network's input (``nn.widen_input``) and the shared learner's networks to more
neighbour slots (``shared.widen_neighbours``, ``train --init`` across ``env.k_nearest``): the
wider networks compute, on a real world's observations, what the narrower ones computed — the
farther neighbours start with zero weight — and a run inside its warm-up keeps them so."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.training import checkpoint
from formation_np.config import EnvConfig, TrainConfig, preset
from formation_np.world.env import FormationEnv
from formation_np.ml.nn import MLP, widen_input
from formation_np.world.scenario import Scenario
from formation_np.learners.parameter_sharing import SharedMADDPG, widen_neighbours
from formation_np.training.harness import train


@settings(max_examples=40, deadline=None)
@given(n_old=st.integers(1, 6), hidden=st.lists(st.integers(1, 5), min_size=1, max_size=2),
       extra=st.integers(0, 4), out=st.integers(1, 3), K=st.integers(1, 2), seed=st.integers(0, 2**16))
def test_a_widened_input_computes_the_same_function_of_the_old_inputs(n_old, hidden, extra, out, K, seed):
    rng = np.random.default_rng(seed)
    sizes = (n_old, *hidden, out)
    net = MLP(sizes, K, rng=rng, final_init=1.0)
    rows = rng.permutation(n_old + extra)[:n_old]
    wide = MLP((n_old + extra, *hidden, out), K, rng=rng)
    wide.params[...] = widen_input(net.params, sizes, rows, n_old + extra)
    x = rng.normal(size=(K, 7, n_old))
    xw = rng.normal(size=(K, 7, n_old + extra))      # the new inputs hold anything
    xw[..., rows] = x
    np.testing.assert_allclose(wide.forward(xw)[0], net.forward(x)[0], rtol=1e-12, atol=1e-12)


def test_widen_input_refuses_what_does_not_fit():
    net = MLP((3, 4, 2), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="flat must have shape"):
        widen_input(net.params[:, :-1], (3, 4, 2), [0, 1, 2], 5)
    with pytest.raises(ValueError, match="rows must be 3 integers"):
        widen_input(net.params, (3, 4, 2), [0, 1], 5)
    with pytest.raises(ValueError, match="distinct"):
        widen_input(net.params, (3, 4, 2), [0, 1, 1], 5)
    with pytest.raises(ValueError, match="distinct"):
        widen_input(net.params, (3, 4, 2), [0, 1, 5], 5)
    with pytest.raises(ValueError, match="n_in must be"):
        widen_input(net.params, (3, 4, 2), [0, 1, 2], 2)


def _scene(n, rng, k, own_state, crowd=0):
    cfg = EnvConfig(observation="nearest", robot="unicycle", k_nearest=k, action="velocity",
                    own_state=own_state, neighbour_velocity="absolute", crowd_sectors=crowd)
    ang = 2 * np.pi * np.arange(n) / n
    ring = 1.5 * np.stack([np.cos(ang), np.sin(ang)], 1)
    sc = Scenario(initial_positions=2 * ring, offsets=ring)
    return cfg, sc


def _outputs(ag, env, act):
    """Actor, approximator and critic outputs of every robot of ``env`` (S rows)."""
    obs, nbr, mask = env.observe(), env.neighbours, env.neighbour_mask      # (B,N,O) (B,N,k) (B,N,k)
    B, N, O = obs.shape
    rows = np.arange(B)[:, None, None]
    S, k = B * N, nbr.shape[-1]
    x = ag._critic_input(obs.reshape(S, O), act.reshape(S, 2), obs[rows, nbr].reshape(S, k, O),
                         act[rows, nbr].reshape(S, k, 2), mask.reshape(S, k))
    return (ag.actors.forward(obs.reshape(S, O))[0], ag.approx.forward(obs.reshape(S, O))[0],
            ag.critics.forward_ones(x)[0][0])


@pytest.mark.parametrize("n", [4, 9])            # 4: the wide slots padded; 9: all six filled
@pytest.mark.parametrize("own_state", [True, False])
@pytest.mark.parametrize("seen", [((3, 0), (6, 0)), ((3, 0), (3, 8)), ((3, 0), (6, 4)), ((3, 8), (6, 8))],
                         ids=["k3-k6", "crowd", "k6-crowd", "k6-kept-crowd"])
def test_widened_shared_networks_compute_what_the_narrow_ones_did_on_a_real_world(n, own_state, seen):
    rng = np.random.default_rng(n)
    B = 5
    p = rng.uniform(-3, 3, (B, n, 2))
    th = rng.uniform(-np.pi, np.pi, (B, n))
    act = rng.uniform(-1, 1, (B, n, 2))
    cfgs, envs, ags = [], [], []
    for k, crowd in seen:
        env_cfg, sc = _scene(n, rng, k, own_state, crowd)
        cfg = TrainConfig(env=env_cfg, dtype="float64", hidden=(16, 16), learner="shared")
        env = FormationEnv(sc, env_cfg, B)
        env.set_state(np.arange(B), p, th)
        cfgs.append(cfg)
        envs.append(env)
        ags.append(SharedMADDPG(env.obs_dim, 2, k, cfg, np.random.default_rng(k)))
    narrow, wide = ags
    for name in ("actors", "critics", "approx"):         # every weight of a visible size
        getattr(narrow, name).params[...] = rng.normal(0, 0.4, getattr(narrow, name).params.shape)
    wide.load_arrays(widen_neighbours(narrow.arrays(), cfgs[0], cfgs[1]))
    before = _outputs(narrow, envs[0], act)
    after = _outputs(wide, envs[1], act)
    assert envs[1].obs_dim > envs[0].obs_dim
    if n == 9 and seen[1][0] == 6:        # the wide world really does see three more robots
        assert envs[1].neighbour_mask.sum() == 2 * envs[0].neighbour_mask.sum()
    for a, b, name in zip(after, before, ("actor", "approximator", "critic")):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=name)
    # targets and Adam's moments widened alike
    arr = wide.arrays()
    for name in ("actors", "critics", "approx"):
        assert arr[f"{name}.adam.M"].shape == arr[f"{name}.params"].shape == arr[f"{name}.target"].shape


def test_widen_neighbours_refuses_a_narrowing_and_other_changes():
    cfg = preset("general")
    arrays = {}
    with pytest.raises(ValueError, match="only be widened"):
        widen_neighbours(arrays, cfg.replace(env={"k_nearest": 4}), cfg)
    with pytest.raises(ValueError, match="env.own_state"):
        widen_neighbours(arrays, cfg, cfg.replace(env={"k_nearest": 6, "own_state": True}))
    with pytest.raises(ValueError, match="crowd map of 8 sectors can only be kept"):
        widen_neighbours(arrays, cfg.replace(env={"crowd_sectors": 8}), cfg.replace(env={"crowd_sectors": 4}))
    with pytest.raises(ValueError, match="env.crowd_radius"):
        widen_neighbours(arrays, cfg.replace(env={"crowd_sectors": 8}),
                         cfg.replace(env={"crowd_sectors": 8, "crowd_radius": 2.0}))
    with pytest.raises(ValueError, match="hidden"):
        widen_neighbours(arrays, cfg, cfg.replace(env={"k_nearest": 6}, hidden=(32, 32)))


CFG = preset("general").replace(
    total_transitions=1320, warmup=660, batch_size=64, hidden=(8, 8), eval_every=1320,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 10})


def test_init_across_k_nearest_starts_from_the_widened_networks(tmp_path):
    def quiet(s):
        pass
    train(CFG, seed=1, out_dir=tmp_path / "first", progress=quiet)
    first = tmp_path / "first" / "final.npz"
    start, icfg, _ = checkpoint.load(first)
    wide = CFG.replace(total_transitions=300, env={"k_nearest": 6})       # inside the warm-up
    res = train(wide, seed=5, progress=quiet, init=first)
    want = widen_neighbours(start, icfg, wide)
    got = res.agent.arrays()
    for key in want:
        if key.endswith((".params", ".target", ".M", ".V")):
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    crowd = CFG.replace(total_transitions=300, env={"crowd_sectors": 8})     # a crowd map added
    got = train(crowd, seed=5, progress=quiet, init=first).agent.arrays()
    want = widen_neighbours(start, icfg, crowd)
    for key in want:
        if key.endswith((".params", ".target", ".M", ".V")):
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    with pytest.raises(ValueError, match="init: k_nearest"):
        train(CFG.replace(env={"k_nearest": 2}), progress=quiet, init=first)
