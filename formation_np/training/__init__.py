"""A training run around a learner: ``loop`` (Algorithm 1), ``harness`` (the run: evaluations,
best checkpoint, signals; ``python -m formation_np.train``), ``checkpoint`` (.npz files),
``logs``, ``resume`` and ``resume_checks`` (the exact resumable state), ``overrides``
(``--set FIELD=VALUE``), ``bench`` (``python -m formation_np.bench``: timings of the update, the
environment and the loop)."""
