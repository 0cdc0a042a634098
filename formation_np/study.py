"""``python -m formation_np.study``: the learned policies against classical controllers, beyond the paper.

The command's code is :mod:`formation_np.evaluation.study` (``--help`` lists its flags).
"""
import sys

from formation_np.evaluation.study import main

if __name__ == "__main__":
    sys.exit(main())
