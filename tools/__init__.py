"""Development tools: instruments that serve work on escortopt, not its users, and are not
installed with it (``pip install`` takes :mod:`escortopt`, :mod:`escortopt.solvers` and
:mod:`escortopt.studies` only).  Each is a script, run from the repository's root:

* ``python tools/roofline.py`` -- each hot kernel of the bench's Dec-CEM step against this
  core's measured peak and bandwidth (:mod:`tools.roofline`);
* ``python tools/bench_builds.py DIR`` -- the Dec-CEM bench step of another checkout and of
  this one, timed in turn (:mod:`tools.bench_builds`);
* ``python tools/team_episodes.py`` -- the samplers study's Dec-CEM and fast-team episodes
  re-run from its store, their planning times compared (:mod:`tools.team_episodes`).
"""
