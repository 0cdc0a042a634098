"""``python -m formation_np.bench``: timings of the update, the environment and training.

The command's code is :mod:`formation_np.training.bench` (``--help`` lists its flags).
"""
import sys

from formation_np.training.bench import main

if __name__ == "__main__":
    sys.exit(main())
