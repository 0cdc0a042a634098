"""formation_np: multi-robot formation control with MADDPG and policy estimation, in NumPy.

A reference implementation and textbook of Liu & Hui, "The Formation Control of Mobile
Autonomous Multi-Agent Systems Using Deep Reinforcement Learning". One concept per module:
``nn`` (MLPs and backprop), ``optim`` (Adam, clipping, soft updates), ``distributions``
(the Gaussian of Eq. (12)), ``replay`` (the replay buffer).
"""
__version__ = "0.1.0"
