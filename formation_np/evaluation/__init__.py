"""How good a policy is: ``rollouts`` (deterministic rollouts, their metrics, ``evaluate_policy``;
``python -m formation_np.evaluate``), ``conditions`` (what an evaluation changes, as data),
``baselines`` (classical controllers: PD + potentials, ORCA), ``plots`` (data in, Figure out),
``study`` and ``ablation`` (``python -m formation_np.study``, ``python -m formation_np.ablation``)."""
