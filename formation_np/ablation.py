"""``python -m formation_np.ablation``: what estimating the others' policies buys (Eq. 13), over seeds.

The command's code is :mod:`formation_np.evaluation.ablation` (``--help`` lists its flags).
"""
import sys

from formation_np.evaluation.ablation import main

if __name__ == "__main__":
    sys.exit(main())
