"""Test oracles and benchmarks: code that only the tests and the bench (``escortopt bench``,
:mod:`studies.bench`) reach.  No other module of :mod:`escortopt` imports this package,
and neither does :mod:`solvers` (``tests/test_layering.py``).

* :mod:`escortopt.reference.detection` -- the references of :mod:`escortopt.detection`
  and :mod:`escortopt.prediction`: the probability in range, the value of a look, the
  ray estimator of "detected at least once" and the estimators' benchmark.
* :mod:`escortopt.reference.bench` -- timings of the compiled kernels.
"""
