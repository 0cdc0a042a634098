"""Solutions of chapter 04's exercises (run: python chapters/solutions/04_policy_gradients.py)."""
import numpy as np

from formation_np.book.exercises import check
from formation_np.ml.nn import MLP, mse
from formation_np.ml.optim import Adam


def train_one_step_task(noise=0.3, true_critic=False, updates=3000, seed=0):
    """The chapter's one-step task, r(s, a) = -(a - sin 3s)^2, learned by DDPG (Eq. 8).

    Returns the actor's mean |mu(s) - sin 3s| after every update (updates,)."""
    rng = np.random.default_rng(seed)
    actor = MLP((1, 32, 1), rng=rng, output="tanh", final_init=0.1)
    critic = MLP((2, 64, 64, 1), rng=rng, final_init=0.1)
    opt_a, opt_c = Adam(actor.params, 1e-3), Adam(critic.params, 3e-3)
    err = np.empty(updates)
    for k in range(updates):
        s = rng.uniform(-1, 1, (128, 1))
        mu, cache_mu = actor.forward(s)
        if true_critic:
            dq_da = -2.0 * (mu - np.sin(3 * s))                 # the exact slope of Q = r
        else:
            a = np.clip(mu + noise * rng.standard_normal((128, 1)), -1, 1)
            q, cache = critic.forward(np.concatenate([s, a], 1))
            _, dq = mse(q, -(a - np.sin(3 * s)) ** 2)
            critic.backward(cache, dq, input_grad=False)
            opt_c.step(critic.grads)
            q, cache_q = critic.forward(np.concatenate([s, mu], 1))
            dq_da = critic.backward(cache_q, np.ones_like(q), param_grads=False)[:, 1:]
        actor.backward(cache_mu, -dq_da / len(s), input_grad=False)
        opt_a.step(actor.grads)
        err[k] = np.abs(mu - np.sin(3 * s)).mean()
    return err


def exercise_1(updates=3000):
    """Without noise every replayed action is a = mu(s): the critic is fitted on one curve of
    (s, a) and its slope across a, which the actor follows, is whatever the network
    extrapolates. The actor then learns slowly or stalls. Returns the final errors
    (with noise 0.3, without noise), each averaged over the last 10 % of updates."""
    tail = max(1, updates // 10)
    return (float(train_one_step_task(0.3, updates=updates)[-tail:].mean()),
            float(train_one_step_task(0.0, updates=updates)[-tail:].mean()))


def exercise_2(updates=3000):
    """With the exact slope the actor is *not* faster at first: Adam's step size (1e-3), not
    the critic, limits how fast the actor moves, and the learned critic's slope is right enough
    early on (both errors are about 0.42 after 100 updates, 0.17 after 1000). The difference
    is the end: the learned critic's own error puts a floor under the actor's (about 0.095
    after 3000 updates), the exact slope does not (about 0.04, still falling).
    Returns the final errors, averaged over the last 10 % (true critic, learned critic)."""
    tail = max(1, updates // 10)
    return (float(train_one_step_task(true_critic=True, updates=updates)[-tail:].mean()),
            float(train_one_step_task(0.3, updates=updates)[-tail:].mean()))


def exercise_3(samples=20000, w=0.5, sigma=0.3, seed=0):
    """Gradient of J(w) = E[-(a - sin 3s)^2] for the policy a = w s (+ Gaussian noise).

    (7), the score function: g = d log pi / dw * Q = ((a - w s) s / sigma^2) * r(s, a), a ~ N(w s, sigma^2).
    (8), deterministic: g = d mu / dw * dQ/da = s * (-2 (w s - sin 3s)).
    Both have the same mean for small sigma, but (7) multiplies by the reward itself, not its
    slope, so its per-sample variance is far larger. Returns (mean 7, var 7, mean 8, var 8)."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, samples)
    a = w * s + sigma * rng.standard_normal(samples)
    r = -(a - np.sin(3 * s)) ** 2
    g7 = (a - w * s) * s / sigma ** 2 * r
    g8 = s * (-2.0 * (w * s - np.sin(3 * s)))
    return float(g7.mean()), float(g7.var()), float(g8.mean()), float(g8.var())


def exercise_4(samples=2000, seed=9):
    """The critic of a_1 alone refitted on data where agent 2 plays a_2 ~ N(0.3, 0.2^2): its
    slope at a_1 = 0.5 is +0.4. A least-squares fit in a_1 alone converges to the conditional
    mean E[r | a_1] = E over a_2 of -(a_1 + a_2 - 1)^2 = -(a_1 + 0.3 - 1)^2 - 0.2^2, whose
    slope is -2 (a_1 - 0.7): +0.4 at a_1 = 0.5 (the old critic, fitted with agent 2 near 0.5,
    says 0 there). It must be refitted after every change of agent 2's policy: a critic without
    the others' actions is only right for the policies that made its data."""
    from formation_np.book.exercises import A1_AT, A2_MEAN, A2_STD
    rng = np.random.default_rng(seed)
    a1 = rng.uniform(-1, 1, samples)
    a2 = A2_MEAN + A2_STD * rng.standard_normal(samples)
    own = np.polyfit(a1, -(a1 + a2 - 1) ** 2, 2)
    return float(np.polyval(np.polyder(own), A1_AT))


if __name__ == "__main__":
    print("04.1 final error with / without noise:", exercise_1())
    print("04.2 final error, true / learned critic:", exercise_2())
    print("04.3 mean, variance of (7) and of (8):", exercise_3())
    check("04.4", exercise_4())
