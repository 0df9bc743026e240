"""Development tools: instruments that serve work on escortopt, not its users, and are not
installed with it (``pip install`` takes :mod:`escortopt`, :mod:`escortopt.solvers` and
:mod:`escortopt.studies` only).  Each is a script, run from the repository's root:

* ``python tools/roofline.py`` -- each hot kernel of the bench's Dec-CEM step against this
  core's measured peak and bandwidth (:mod:`tools.roofline`);
* ``python tools/bench_builds.py DIR`` -- the Dec-CEM bench step of another checkout and of
  this one, timed in turn (:mod:`tools.bench_builds`);
* ``python tools/team_episodes.py`` -- the samplers study's Dec-CEM and fast-team episodes
  re-run from its store, their planning times compared (:mod:`tools.team_episodes`);
* ``python tools/typecheck.py`` -- mypy over the installed layout (``make lint``);
* ``python tools/interop_bench.py`` -- one closed-loop step of the do-mpc and rockit MPCs
  beside the project's IPOPT and iLQR PA;
* ``python tools/moving_diagnosis.py`` -- the moving study's main cell re-run and its
  collisions taken apart (what the PA hits, when it was last looked at, where the escort was).
"""
