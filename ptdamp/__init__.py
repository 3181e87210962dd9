"""ptdamp: active powertrain-vibration damping. The repository's top-level folders are
installed under this one name (ptdamp.service, ptdamp.drivers, ptdamp.sim, ptdamp.configs;
docs/operation.md, "Package layout"), so nothing named `service` or `sim` lands in
site-packages.

The control core works on 6x6 matrices. A threaded BLAS gains nothing there, and its
worker threads spin on the second core that the simulator, the daemon or another study
worker needs (measured: one 6 s run cost 0.50 s of CPU for 0.28 s of wall time).
So unless the environment says otherwise, BLAS gets one thread. This has to happen
before numpy is first imported, which is why it lives here.
"""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
