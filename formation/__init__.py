"""formation: distributed formation control of unicycle robots.

The core (this package) is pure functions on numpy arrays, one module per
concept: :mod:`unicycle` (body), :mod:`camera` (measurement), :mod:`trajectory`
(references), :mod:`topology` (graph), :mod:`controller` (the control law),
:mod:`exchange` (emulated communication), :mod:`indicators` (P_T),
:mod:`config` (the TOML file), :mod:`scenario` (config -> arrays),
:mod:`simulation` (the in-process reference loop), :mod:`stability`,
:mod:`wire` (keys and payloads) and :mod:`results` (outputs).
The processes live in :mod:`formation.agents`, :mod:`formation.tracker` and
:mod:`formation.supervisor`.
"""

import os as _os

# Every matrix here is small: one BLAS thread is faster, and several oversubscribe small hosts
# (the eigenvalue problems of `formation stability` ran 10-50x slower on a busy 2-core machine).
# Takes effect when formation is imported before numpy, as the console script does.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
