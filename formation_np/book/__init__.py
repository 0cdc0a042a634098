"""What the chapters (``chapters/*.py``) call: ``chapter`` (show code, save figures, budgets),
``exercises`` (the exercises' check functions)."""
