"""The solvers' module-level caches of built graphs are bounded (least recently used out)."""

from solvers.symbolic_reward import BoundedCache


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


def test_compiled_kernels_call_only_compiled_functions_of_their_own_file():
    """numba's on-disk cache (cache=True) revalidates a function against its own source
    file only: a compiled function that calls one from another module keeps a stale copy
    of it after that module changes.  So no module with compiled functions imports a
    compiled function from another module (escortopt.prediction's twin lives in kernels)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    for name in ("escortopt.kernels", "escortopt.prediction", "escortopt.detection", "escortopt.sampling"):
        module = importlib.import_module(name)
        foreign = [attr for attr, value in vars(module).items()
                   if isinstance(value, CPUDispatcher) and value.py_func.__module__ != name]
        assert not foreign, f"{name} imports compiled functions of other modules: {foreign}"
