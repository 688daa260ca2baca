"""Session-wide test settings."""

from __future__ import annotations

import os
import tempfile

# The service keeps a journal of the aircraft it holds under $XDG_STATE_HOME by default: point it
# at a folder of this run's own, so that no test writes into the home of whoever runs the suite,
# and no test inherits a journal left by another run. Children (the e2e services) inherit it.
os.environ["XDG_STATE_HOME"] = tempfile.mkdtemp(prefix="gs-test-state-")
