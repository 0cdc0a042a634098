"""The machine learning, written by hand in NumPy and knowing nothing of robots: ``nn`` (stacked
MLPs, backprop), ``optim`` (Adam, clipping, soft updates), ``distributions`` (the Gaussian of
Eq. (12)), ``replay`` (the replay buffers), ``actor_critic`` (the actor, critic and approximator
networks with their targets, what both learners share), ``gradcheck`` (finite differences)."""
