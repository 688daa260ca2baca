"""Session-wide test settings.

The service keeps a journal of the aircraft it holds under $XDG_STATE_HOME by default: it points
at a folder of this run's own, so that no test writes into the home of whoever runs the suite,
and no test inherits a journal left by another run. Children (the e2e services) inherit it.

Hypothesis profiles for the fuzz suites (tests/test_fuzz_*.py). ``fuzz`` (the default):
derandomized (the same examples on every run and every machine, so a CI failure reproduces
exactly), no example database (nothing written to the checkout), no per-example deadline (two
shared cores: a slow example is not a bug; the campaign in tests/fuzz_campaign.py times out
hangs), and few enough examples that the fuzz suite stays under a minute.
``HYPOTHESIS_PROFILE=fuzz-long`` runs ten times as many, still derandomized.
"""

import os
import tempfile

from hypothesis import HealthCheck, settings

os.environ["XDG_STATE_HOME"] = tempfile.mkdtemp(prefix="gs-test-state-")

_common = dict(derandomize=True, database=None, deadline=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.filter_too_much])
settings.register_profile("fuzz", max_examples=150, **_common)
settings.register_profile("fuzz-long", max_examples=1500, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fuzz"))
