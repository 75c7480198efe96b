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

__version__ = "0.1.0"
