"""Test set-up: hypothesis profiles chosen by FORMATION_NP_TEST_PROFILE (ci | dev | thorough).

``ci`` (the default) is derandomized: the same examples every run, so CI is reproducible;
``dev`` and ``thorough`` draw new examples each run to keep searching (thorough: 500 a property,
all passing when this was written)."""
import os

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile("ci", max_examples=25, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=60, deadline=None)
settings.register_profile("thorough", max_examples=500, deadline=None)
settings.load_profile(os.environ.get("FORMATION_NP_TEST_PROFILE", "ci"))
