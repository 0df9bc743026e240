"""Test oracles: reference implementations that only the tests reach (no module of
:mod:`escortopt`, :mod:`escortopt.solvers` or :mod:`escortopt.studies` imports them: ``tests/test_layering.py``).

* :mod:`tests.oracles.detection` -- the references of :mod:`escortopt.detection`
  and :mod:`escortopt.prediction`: the probability in range, the value of a look, the
  ray estimator of "detected at least once" and the estimators' benchmark.
* :mod:`tests.oracles.ilqr` -- the numpy backward pass, box QP and adjoint gradient of
  :mod:`escortopt.solvers.ilqr`, which its compiled kernels (:mod:`escortopt.solvers.ilqr.kernels`) are checked against.
* :mod:`tests.oracles.bench` -- timings of the full-covariance PA reward and of a naive
  detection-aware prediction.
"""
