"""formation: distributed formation control of unicycle robots.

The core (this package) is pure functions on numpy arrays, one module per
concept: :mod:`unicycle` (body), :mod:`camera` (measurement), :mod:`trajectory`
(references), :mod:`topology` (graph), :mod:`controller` (the control law),
:mod:`exchange` (emulated communication), :mod:`indicators` (P_T),
:mod:`config` (the TOML file), :mod:`scenario` (config -> arrays),
:mod:`stability`, :mod:`wire` (keys and payloads), :mod:`record` (the
per-frame record) and :mod:`results` (outputs). On top of it:
:mod:`simulation` (the reference loop, driving the roles' own logic),
:mod:`reference`, :mod:`sweep`, :mod:`sweep_rows`, :mod:`plots`, :mod:`report`,
and the commands (:mod:`cli`, :mod:`roles`, :mod:`launch`). The processes
live in :mod:`formation.agents`, :mod:`formation.tracker` and
:mod:`formation.supervisor`. The design: ``docs/design.md``.
"""

import os as _os

# Every matrix here is small: one BLAS thread is faster, and several oversubscribe small hosts
# (the eigenvalue problems of `formation stability` ran 10-50x slower on a busy 2-core machine).
# Takes effect when formation is imported before numpy, as the console script does.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
