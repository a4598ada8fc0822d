"""The filter package imports filterpy without ``scipy.stats`` and ``scipy.ndimage``
(``estimation/_filterpy.py``), and what needs them still works, loaded on first use. In a
fresh interpreter: the test process has imported both long before."""

from __future__ import annotations

import subprocess
import sys

PROGRAM = """
import sys
import numpy as np
import estimation
from flightapp.app import cli  # the flight app's whole import
assert "filterpy.kalman" in sys.modules
assert "scipy.stats" not in sys.modules, "scipy.stats imported at start"
assert "scipy.ndimage" not in sys.modules, "scipy.ndimage imported at start"
import filterpy.stats
from filterpy.kalman import KalmanFilter
x, mean, cov = np.array([1.0, 2.0]), np.zeros(2), np.diag([1.0, 4.0])
got = filterpy.stats.logpdf(x, mean, cov)
assert "scipy.stats" in sys.modules  # loaded on first use
from scipy.stats import multivariate_normal
assert abs(got - multivariate_normal(mean, cov).logpdf(x)) < 1e-12, got
assert filterpy.stats.gaussian(0.0, 0.0, 1.0) > 0.39  # any other name, once loaded
kf = KalmanFilter(dim_x=2, dim_z=1)
kf.update(np.array([[0.5]]))
assert np.isfinite(kf.log_likelihood)  # filterpy's own use of it
from filterpy.discrete_bayes import normalize
assert normalize(np.array([1.0, 3.0])).tolist() == [0.25, 0.75]
import filterpy.discrete_bayes as db
assert db.predict is not None and "scipy.ndimage" in sys.modules
print("ok")
"""


def test_estimation_imports_filterpy_without_scipy_stats_or_ndimage_until_used() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]
