"""Test-wide settings."""

import os

# As in app.cli: keep torch's OpenMP threads from spinning against numba's (set before torch).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
