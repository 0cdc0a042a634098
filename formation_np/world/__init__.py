"""The formation world, knowing nothing of learning: ``kinematics`` and ``robots`` (how a robot
moves), ``consensus`` (graphs and the reference, Eq. (15)), ``rewards`` (Eq. (16)),
``scenario`` (starts and formations, scenario files), ``observation`` (what a robot sees),
``env`` (B worlds of N robots stepped at once), ``hard_starts`` and ``tasks`` (families of
starts; random formations, the world of many tasks)."""
