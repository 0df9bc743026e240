"""Studies, benchmarks and the command-line interface of escortopt.

Every study is one module of the same shape, named as ``escortopt study <name>`` names it:
``fig3``, ``fig4``, ``estimators``, ``solvers``, ``comms``, ``vehicles`` and
``calibrate``.  Each has ``NAME`` and ``HELP``, ``add_arguments(parser)`` (its own
options), ``runs(base, ...)`` (its :class:`~escortopt.studies.sweep.RunSpec` s), ``summarise(records)``
(tidy rows), ``format_tables(...)`` (the README's Markdown tables) and ``run(args)`` (the
whole command).  What they share: :mod:`escortopt.studies.sweep` (the runner), :mod:`escortopt.studies.store`,
:mod:`escortopt.studies.runner` (engine options, the checked and locked store), :mod:`escortopt.studies.tables`,
:mod:`escortopt.studies.stats` and the figures (:mod:`escortopt.studies.figures`, :mod:`escortopt.studies.plots`).
:mod:`escortopt.studies.cli` only parses and dispatches; docs/adding-a-study.md says how to add one.
"""
