"""The world behind other libraries' interfaces (optional extras): ``vector`` (a Gymnasium
``VectorEnv``), ``pettingzoo`` (a PettingZoo ``ParallelEnv``). Import them as
``formation_np.vector`` and ``formation_np.pettingzoo``."""
