"""Studies, benchmarks and the command-line interface of escortopt (installed as
``escortopt.studies``).

Every study is one module, named as ``escortopt study <name>`` names it (the names are
:data:`escortopt.studies.cli.STUDIES`); each is a :class:`~escortopt.studies.runner.StudyModule`:
``NAME``, ``HELP``, ``add_arguments(parser)``, ``plan(args)`` (its run specs) and
``outputs(args, plan, records)`` (its files, figure and printed tables), which
:func:`~escortopt.studies.runner.run_study` runs.  What they share: :mod:`escortopt.studies.sweep`
(the runner), :mod:`escortopt.studies.store`, :mod:`escortopt.studies.runner`,
:mod:`escortopt.studies.tables`, :mod:`escortopt.studies.stats` and the figures
(:mod:`escortopt.studies.figures`, :mod:`escortopt.studies.plots`).
:mod:`escortopt.studies.cli` only parses and dispatches; docs/adding-a-study.md says how to add one.
"""

if __name__ != "escortopt.studies":  # this folder, imported by its folder's name from the repository's root
    raise ImportError(f"{__name__!r} is the package escortopt.studies: import it by that name (a second name "
                      "would load each of its modules twice, and their compiled caches under both names)")

