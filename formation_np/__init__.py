"""formation_np: multi-robot formation control with MADDPG and policy estimation, in NumPy.

A reference implementation and textbook of Liu & Hui, "The Formation Control of Mobile
Autonomous Multi-Agent Systems Using Deep Reinforcement Learning". One concept per module, one
layer per folder, from the bottom up: ``config`` and ``cli`` (the settings, what every command
shares), ``ml`` (networks, Adam, the Gaussian of Eq. (12), replay), ``world`` (robots,
consensus, the environment), ``learners`` (the learner contract, its registry and the two
learners), ``training`` (Algorithm 1 and the run around it), ``evaluation`` (rollouts, metrics,
classical controllers, the study), ``adapters`` (Gymnasium, PettingZoo), ``book`` (what the
chapters call); the commands ``python -m formation_np.X`` on top (README, "Layout").
"""
__version__ = "0.1.0"
