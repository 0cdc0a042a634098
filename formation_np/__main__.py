"""``python -m formation_np``: the project's front door (a short tour until the figures exist)."""
import numpy as np

from formation_np.nn import MLP


def main() -> None:
    rng = np.random.default_rng(0)
    net = MLP((4, 64, 64, 2), K=4, output="tanh", rng=rng)
    y = net(rng.standard_normal((4, 8, 4)))
    print(f"formation_np: 4 stacked actors, outputs {y.shape}, max |a| = {np.abs(y).max():.4f}")


if __name__ == "__main__":
    main()
