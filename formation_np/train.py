"""``python -m formation_np.train``: train a policy (from scratch, resumed, or from a checkpoint).

The command's code is :mod:`formation_np.training.harness` (``--help`` lists its flags).
"""
import sys

from formation_np.training.harness import main

if __name__ == "__main__":
    sys.exit(main())
