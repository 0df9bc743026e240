"""The solvers' module-level caches of built graphs are bounded (least recently used out)."""

from escortopt.solvers.symbolic_reward import BoundedCache


def test_bounded_cache_keeps_the_most_recently_used_entries():
    built = []

    def build(k):
        built.append(k)
        return k * 10

    cache = BoundedCache(size=2)
    assert cache.get_or_build(1, lambda: build(1)) == 10
    assert cache.get_or_build(2, lambda: build(2)) == 20
    assert cache.get_or_build(1, lambda: build(1)) == 10  # a hit: 1 is now the most recent
    assert cache.get_or_build(3, lambda: build(3)) == 30  # 2, the least recent, goes
    assert list(cache) == [1, 3] and built == [1, 2, 3]
    assert cache.get_or_build(2, lambda: build(2)) == 20 and built == [1, 2, 3, 2]
    assert len(cache) == 2


def _modules():
    """Every module of the escortopt and solvers packages and of the test oracles, imported."""
    import importlib
    import pkgutil

    import escortopt
    import tests.oracles
    from escortopt import solvers

    for package in (escortopt, solvers, tests.oracles):
        yield package
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            yield importlib.import_module(info.name)


def _compiled_functions():
    """(module name, name, dispatcher) of every compiled function, in the module defining it."""
    from numba.core.registry import CPUDispatcher

    for module in _modules():
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == module.__name__:
                yield module.__name__, attr, value


def compiled_modules() -> set[str]:
    """The modules that define compiled functions."""
    return {name for name, _, _ in _compiled_functions()}


def test_the_compiled_modules_are_found():
    assert {"escortopt.kernels.rollouts", "escortopt.kernels.avoid", "escortopt.kernels.moving",
            "escortopt.kernels.looks", "escortopt.kernels.escort", "tests.oracles.detection",
            "escortopt.sampling", "escortopt.solvers.cem"} <= compiled_modules()


def test_compiled_kernels_call_only_compiled_functions_of_their_own_file():
    """numba's on-disk cache (cache=True) revalidates a function against its own source
    file only: a compiled function that calls one from another module keeps a stale copy
    of it after that module changes.  So no module with compiled functions imports a
    compiled function from another module (the kernels are split so that each compiled
    file is self-contained, and compose across files from Python; the package
    escortopt.kernels, which only re-exports them, defines none)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    for name in sorted(compiled_modules()):
        module = importlib.import_module(name)
        foreign = [attr for attr, value in vars(module).items()
                   if isinstance(value, CPUDispatcher) and value.py_func.__module__ != name]
        assert not foreign, f"{name} imports compiled functions of other modules: {foreign}"


def _code_names(code):
    """The global names a function's code (and the code of functions nested in it) reads."""
    names = set(code.co_names)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            names |= _code_names(const)
    return names


def _top_level_names(path):
    """Names a module's own file binds at top level (assignments, defs, classes, not imports)."""
    import ast

    tree = ast.parse(open(path, encoding="utf-8").read())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
    return names


def test_compiled_kernels_read_no_constants_of_another_file():
    """numba freezes a global a compiled function reads (an array, a float) into the cached
    machine code, and revalidates the cache against the function's own file only: a
    constant imported from another module (prediction's normal-cdf table, say) would stay
    the old one in the cache after that module changed.  So every global a compiled
    function reads is a module (math, np), a builtin, or bound in its own file; anything
    else is passed as an argument."""
    import math
    import types

    import numpy as np

    bad = []
    for module, attr, fn in _compiled_functions():
        own = _top_level_names(fn.py_func.__code__.co_filename)
        for name in sorted(_code_names(fn.py_func.__code__)):
            if name not in fn.py_func.__globals__:
                continue  # a builtin or an attribute name (co_names holds those too)
            value = fn.py_func.__globals__[name]
            if isinstance(value, types.ModuleType):
                if value not in (math, np):  # (another module's compiled function, reached as an attribute)
                    bad.append(f"{module}.{attr} reads the module {name}")
            elif name not in own:
                bad.append(f"{module}.{attr} reads {name}")
    assert not bad, bad


def test_the_compiled_corridor_takes_the_cut_and_cap_from_prediction(monkeypatch):
    """The compiled corridor estimator's cut (CUT_STD) and end-cap (CAP_STD) bounds are
    prediction's, passed at every call: changing them changes the compiled result as it
    changes the numpy reference's, and the two still agree."""
    import numpy as np

    from escortopt import kernels, prediction

    rng = np.random.default_rng(5)
    K, T, N, R = 40, 8, 30, 6.0
    P = np.cumsum(rng.uniform(-1, 3, (K, T, 2)), axis=1)
    mean = rng.uniform(-10, 30, (N, 2))
    std = rng.uniform(0.5, 4.0, N)
    before = kernels.looks_kernel(P, mean, std, R, 0.8)
    for name, value in (("CUT_STD", 1.5), ("CAP_STD", 0.5)):
        with monkeypatch.context() as m:
            m.setattr(prediction, name, value)
            got = kernels.looks_kernel(P, mean, std, R, 0.8)
            ref = prediction.escort_looks(P, mean, std, R, 0.8)
            assert not np.array_equal(got[0], before[0]), name
            for g, r in zip(got, ref, strict=True):
                np.testing.assert_allclose(g, r.T, rtol=1e-10, atol=1e-12)


def test_prediction_does_not_import_the_kernels():
    """The numpy reference of the detection-aware prediction is imported by the kernels
    (for its constants and its numpy functions), never the other way round."""
    import ast

    import escortopt.prediction as prediction

    tree = ast.parse(open(prediction.__file__, encoding="utf-8").read())
    imported = {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {a.name for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                 for a in node.names}
    assert not any("kernels" in name for name in imported), imported
