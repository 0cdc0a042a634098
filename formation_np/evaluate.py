"""``python -m formation_np.evaluate``: rollouts of a policy (or a controller) and their metrics.

The command's code is :mod:`formation_np.evaluation.rollouts` (``--help`` lists its flags).
"""
import sys

from formation_np.evaluation.rollouts import main

if __name__ == "__main__":
    sys.exit(main())
