"""The compiled moving-object kernels, bit for bit: ``kernels.moving_base`` and
``kernels.escort_moving`` against the implementation they had at 40ed1ff (before the speed
work of the moving step), kept below as the reference and compiled with the
kernels' own flags.

Every output is compared with ``np.array_equal`` on random problems that cover what the
kernels branch on: several sample blocks and a short last block, horizons that are and are
not multiples of four, no PA and several, mates' looks of 0-3 per step, P_O so close to 1
that the products are flushed within the horizon, objects nobody looks at, and
``want_avoid`` False.  A second check hashes the outputs on a few fixed problems against
digests made at 40ed1ff (it guards the reference copy itself), computed on the reference
target of ``tests/test_step_regression.py`` (numba pinned to Haswell, in a child process):
the kernels' bits follow the CPU numba compiles them for.  Only on x86-64 hosts with AVX2
and FMA, where that target runs."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from escortopt import kernels, motion
from escortopt.kernels import avoid
from escortopt.kernels.layout import _planes
from tests.test_step_regression import _host_has_fma_avx2, _pinned_env

pytestmark = pytest.mark.skipif(not _host_has_fma_avx2(), reason="the reference bits are those of AVX2 and FMA kernels")

_SIMD = {"reassoc", "contract"}
_PRUNE_Z = 40.0
_BLOCK = 64
_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10 = avoid._exp_coefficients()
_EXP_CENTRE = math.exp(-0.3125)


# --- the reference: escortopt/kernels/avoid.py's moving kernels at 40ed1ff, verbatim ---------

@njit(fastmath=_SIMD, cache=True)
def _exp_neg(z):
    d = z * (1.0 / 64.0) - 0.3125
    p = _C10
    p = p * d + _C9
    p = p * d + _C8
    p = p * d + _C7
    p = p * d + _C6
    p = p * d + _C5
    p = p * d + _C4
    p = p * d + _C3
    p = p * d + _C2
    p = p * d + _C1
    p = p * d + _C0
    p *= _EXP_CENTRE
    p *= p
    p *= p
    p *= p
    p *= p
    p *= p
    return p * p


@njit(cache=True)
def _flush(prod, acc):
    for j in range(prod.shape[0]):
        acc[j] += math.log(prod[j])
        prod[j] = 1.0


@njit(fastmath=_SIMD, cache=True)
def _mul_factors_at(xt, yt, mx, my, amp, inv, prod):
    for j in range(prod.shape[0]):
        dx = xt[j] - mx
        dy = yt[j] - my
        z = (dx * dx + dy * dy) * inv
        f = 1.0 - amp * _exp_neg(min(z, _PRUNE_Z))
        prod[j] *= f if z < _PRUNE_Z else 1.0


@njit(fastmath=_SIMD, cache=True)
def _smooth_lanes(nn, m, c0, dt, q, noise_var, pred, filt, s):
    T = nn.shape[0]
    P0, P1, P2, F0, F1, F2 = pred[0], pred[1], pred[2], filt[0], filt[1], filt[2]
    qa, qb, qc = q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt
    first, last = T, -1
    for t in range(T):
        for c in range(m):
            if nn[t, c] > 0:
                first = min(first, t)
                last = max(last, t)
    pp, pv, vv = c0[0], c0[1], c0[2]
    for t in range(first):
        pp, pv, vv = pp + 2.0 * dt * pv + dt * dt * vv + qa, pv + dt * vv + qb, vv + qc
        for c in range(m):
            P0[t, c], P1[t, c], P2[t, c] = pp, pv, vv
            F0[t, c], F1[t, c], F2[t, c] = pp, pv, vv
    for t in range(first, T):
        for c in range(m):
            if t > 0:
                fp, fv, fw = F0[t - 1, c], F1[t - 1, c], F2[t - 1, c]
            else:
                fp, fv, fw = c0[0], c0[1], c0[2]
            pp = fp + 2.0 * dt * fv + dt * dt * fw + qa
            pv = fv + dt * fw + qb
            vv = fw + qc
            P0[t, c], P1[t, c], P2[t, c] = pp, pv, vv
            n = nn[t, c]
            w = n / (n * pp + noise_var)
            kp, kv = w * pp, w * pv
            F0[t, c] = pp - kp * pp
            F1[t, c] = pv - kp * pv
            F2[t, c] = vv - kv * pv
    for t in range(T):
        for c in range(m):
            s[t, c] = F0[t, c]
    if last < 1:
        return
    sp, sv, sw = F0[last, :m].copy(), F1[last, :m].copy(), F2[last, :m].copy()
    for t in range(last - 1, -1, -1):
        if t >= first:
            for c in range(m):
                g = _rts_gain(F0[t, c], F1[t, c], F2[t, c], P0[t + 1, c], P1[t + 1, c], P2[t + 1, c], dt)
                sp[c], sv[c], sw[c] = _rts_apply(g, F0[t, c], F1[t, c], F2[t, c], P0[t + 1, c], P1[t + 1, c],
                                                 P2[t + 1, c], sp[c], sv[c], sw[c])
                s[t, c] = sp[c]
        else:
            g = _rts_gain(F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], dt)
            for c in range(m):
                sp[c], sv[c], sw[c] = _rts_apply(g, F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0],
                                                 P2[t + 1, 0], sp[c], sv[c], sw[c])
                s[t, c] = sp[c]


@njit(fastmath=_SIMD, cache=True, inline="always")
def _rts_gain(fpp, fpv, fvv, ppp, ppv, pvv, dt):
    idet = 1.0 / (ppp * pvv - ppv * ppv)
    a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv
    return ((a00 * pvv - a01 * ppv) * idet, (a01 * ppp - a00 * ppv) * idet,
            (a10 * pvv - a11 * ppv) * idet, (a11 * ppp - a10 * ppv) * idet)


@njit(fastmath=_SIMD, cache=True, inline="always")
def _rts_apply(g, fpp, fpv, fvv, ppp, ppv, pvv, sp, sv, sw):
    g00, g01, g10, g11 = g
    d00, d01, d11 = sp - ppp, sv - ppv, sw - pvv
    h00, h01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
    h10, h11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
    return fpp + h00 * g00 + h01 * g01, fpv + h00 * g10 + h01 * g11, fvv + h10 * g10 + h11 * g11


@njit(fastmath=_SIMD, cache=True)
def _lane_factors(px, py, m, mx, my, amp, inv, prod):
    for c in range(m):
        dx = px[c] - mx
        dy = py[c] - my
        z = (dx * dx + dy * dy) * inv[c]
        f = 1.0 - amp[c] * _exp_neg(min(z, _PRUNE_Z))
        prod[c] *= f if z < _PRUNE_Z else 1.0


@njit(fastmath=_SIMD, cache=True)
def _lane_coefficients(s, m, p_obstacle, r2, amp, inv):
    for t in range(s.shape[0]):
        for c in range(m):
            b = r2 + s[t, c]
            amp[t, c] = p_obstacle * r2 / b
            inv[t, c] = 0.5 / b


@njit(cache=True)
def _lane_terms(PX, PY, a, sel, m, k0, mean_t, i, amp, inv, chunk, gx, gy, prod, acc):
    T = amp.shape[0]
    for c in range(m):
        prod[c], acc[c] = 1.0, 0.0
    count = 0
    for t in range(T):
        for c in range(m):
            gx[c], gy[c] = PX[a, t, k0 + sel[c]], PY[a, t, k0 + sel[c]]
        if count >= chunk:
            for c in range(m):
                acc[c] += math.log(prod[c])
                prod[c] = 1.0
            count = 0
        _lane_factors(gx, gy, m, mean_t[t, i, 0], mean_t[t, i, 1], amp[t], inv[t], prod)
        count += 1
    for c in range(m):
        acc[c] += math.log(prod[c])


@njit(fastmath=_SIMD, cache=True)
def _looked(OX, OY, mates, mean_t, i, k0, n, R2, own, hit):
    for j in range(n):
        hit[j] = 0.0
    for t in range(OX.shape[0] if own else mates.shape[1]):
        if own:
            mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
            xt, yt = OX[t, k0:k0 + n], OY[t, k0:k0 + n]
            for j in range(n):
                dx, dy = xt[j] - mx, yt[j] - my
                hit[j] += 1.0 if dx * dx + dy * dy < R2 else 0.0
        else:
            row = mates[i, t, k0:k0 + n]
            for j in range(n):
                hit[j] += row[j]


@njit(cache=True)
def _moving_pass(OX, OY, mates, PX, PY, mean_t, var_t, C, dt, q, noise_var, R2, p_obstacle, r_obj, base,
                 base_gain, want_avoid, chunk, blocks, own):
    T, K = PX.shape[1], PX.shape[2]
    N, A = mean_t.shape[1], PX.shape[0]
    r2 = r_obj * r_obj
    d_lp, d_gain = np.zeros((A, K)), np.zeros(K)
    B = _BLOCK
    nn, s = np.zeros((T, B)), np.zeros((T, B))
    amp, inv = np.zeros((T, B)), np.zeros((T, B))
    pred, filt = np.zeros((3, T, B)), np.zeros((3, T, B))
    sel = np.zeros(B, dtype=np.int64)
    hit = np.zeros(B)
    gx, gy, prod, acc = np.zeros(B), np.zeros(B), np.zeros(B), np.zeros(B)
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        n_b = k1 - k0
        for i in range(N):
            _looked(OX, OY, mates, mean_t, i, k0, n_b, R2, own, hit)
            m = 0
            for j in range(n_b):
                if hit[j] > 0:
                    sel[m] = j
                    m += 1
            if m == 0:
                continue
            for t in range(T):
                mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
                for c in range(m):
                    k = k0 + sel[c]
                    n = mates[i, t, k]
                    if own:
                        dx, dy = OX[t, k] - mx, OY[t, k] - my
                        n += 1.0 if dx * dx + dy * dy < R2 else 0.0
                    nn[t, c] = n
            _smooth_lanes(nn, m, C[i], dt, q, noise_var, pred, filt, s)
            for c in range(m):
                k = k0 + sel[c]
                g = math.log(var_t[T - 1, i] / s[T - 1, c])
                if own:
                    d_gain[k] += g - base_gain[i, k]
                else:
                    base_gain[i, k] = g
            if want_avoid:
                _lane_coefficients(s, m, p_obstacle, r2, amp, inv)
                for a in range(A):
                    _lane_terms(PX, PY, a, sel, m, k0, mean_t, i, amp, inv, chunk, gx, gy, prod, acc)
                    for c in range(m):
                        k = k0 + sel[c]
                        if own:
                            d_lp[a, k] += acc[c] - base[a, i, k]
                        else:
                            base[a, i, k] = acc[c]
    return d_lp, d_gain


@njit(cache=True)
def _moving_terms_cur(PX, PY, mean_t, amp, inv, chunk):
    A, T, K = PX.shape
    N = mean_t.shape[1]
    out = np.zeros((A, N, K))
    prod, acc = np.ones(K), np.zeros(K)
    for a in range(A):
        for i in range(N):
            prod[:], acc[:] = 1.0, 0.0
            count = 0
            for t in range(T):
                if count >= chunk:
                    _flush(prod, acc)
                    count = 0
                _mul_factors_at(PX[a, t], PY[a, t], mean_t[t, i, 0], mean_t[t, i, 1], amp[t, i], inv[t, i], prod)
                count += 1
            _flush(prod, acc)
            out[a, i] = acc
    return out


def _blocks(K):
    return np.append(np.arange(0, K, _BLOCK), K).astype(np.int64)


def _chunk(p_obstacle):
    if p_obstacle <= 1e-100:
        return 1 << 30
    return int(min(max(1.0, math.log(1e-300) / math.log1p(-p_obstacle)), 1 << 30))


def _coefficients(var_t, p_obstacle, r_obj):
    b = r_obj * r_obj + np.asarray(var_t, dtype=float)
    return p_obstacle * r_obj * r_obj / b, 0.5 / b


def reference_moving_base(mates_nt, pa_P, tr, noise_var, p_obstacle, r_obj):
    PX, PY = _planes(pa_P)
    amp, inv = _coefficients(tr.var, float(p_obstacle), float(r_obj))
    chunk = _chunk(p_obstacle)
    cur = _moving_terms_cur(PX, PY, tr.mean, amp, inv, chunk)
    base, gain = cur.copy(), np.zeros((tr.mean.shape[1], PX.shape[2]))
    dummy = np.zeros((PX.shape[1], PX.shape[2]))
    _moving_pass(dummy, dummy, mates_nt, PX, PY, tr.mean, tr.var, tr.C, tr.dt, tr.q, float(noise_var), 0.0,
                 float(p_obstacle), float(r_obj), base, gain, True, chunk, _blocks(PX.shape[2]), False)
    return cur, base, gain


def reference_escort_moving(own_P, mates_nt, pa_P, tr, noise_var, sensing_range, p_obstacle, r_obj, base_terms,
                            base_gain, want_avoid=True):
    OX, OY = _planes(own_P)
    PX, PY = _planes(pa_P)
    return _moving_pass(OX, OY, mates_nt, PX, PY, tr.mean, tr.var, tr.C, tr.dt, tr.q, float(noise_var),
                        float(sensing_range) ** 2, float(p_obstacle), float(r_obj), base_terms, base_gain,
                        bool(want_avoid), _chunk(p_obstacle), _blocks(OX.shape[1]), True)


# --- the problems ----------------------------------------------------------------------------

def _problem(seed):
    """A random moving-belief problem: (track, own (K, T, 2), pa (K, A, T, 2), mates (N, T, K),
    noise variance, sensing range, P_O, r_O)."""
    rng = np.random.default_rng(seed)
    K = int(rng.choice([1, 17, 64, 150, 200, 321]))
    T = int(rng.choice([1, 2, 5, 9, 12, 13, 20, 23]))
    A = int(rng.choice([0, 1, 2, 3]))
    N = int(rng.integers(1, 12))
    side = float(rng.uniform(20, 150))  # on the larger maps most avoid terms are pruned
    C = np.stack([rng.uniform(0.5, 25, N), rng.uniform(-0.5, 0.5, N), rng.uniform(0.05, 1, N)], 1)
    q = float(rng.choice([0.0, 0.02, 0.3]))
    dt = float(rng.choice([0.5, 1.0]))
    tr = motion.track(rng.uniform(0, side, (N, 2)), rng.normal(0, 1, (N, 2)), C, T, dt, q)
    own = rng.uniform(0, side, (K, T, 2))
    pa = rng.uniform(0, side, (K, A, T, 2))
    mates = (rng.random((N, T, K)) < rng.uniform(0, 0.3)) * rng.integers(1, 4, (N, T, K)).astype(float)
    if N > 2:
        mates[-1] = 0.0  # an object the mates never look at
    p_obstacle = float(rng.choice([0.95, 0.5, 1.0 - 2.0**-53]))  # the last: products flushed every 18 factors
    return tr, own, pa, mates, float(rng.uniform(0.5, 2.0)), float(rng.uniform(4, 15)), p_obstacle, 3.0


def _run(fns, seed, want_avoid=True, looks_dtype=float):
    base_fn, escort_fn = fns
    tr, own, pa, mates, noise_var, R, p_obstacle, r_obj = _problem(seed)
    mates = mates.astype(looks_dtype)
    cur, base, gain = base_fn(mates, pa, tr, noise_var, p_obstacle, r_obj)
    d_lp, d_gain = escort_fn(own, mates, pa, tr, noise_var, R, p_obstacle, r_obj, base, gain, want_avoid)
    return cur, base, gain, d_lp, d_gain


def _same_bits(got, want):
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        assert np.array_equal(g.view(np.int64), w.view(np.int64)), "not bit for bit"


CURRENT = (kernels.moving_base, kernels.escort_moving)
REFERENCE = (reference_moving_base, reference_escort_moving)


@pytest.mark.parametrize("want_avoid", [True, False])
def test_moving_kernels_are_those_of_40ed1ff_bit_for_bit(want_avoid):
    for seed in range(60):
        _same_bits(_run(CURRENT, seed, want_avoid), _run(REFERENCE, seed, want_avoid))


def test_the_compiled_look_counts_type_gives_the_same_bits():
    """The planner passes the mates' looks as kernels.LOOKS_DTYPE (look_counts_moving's
    type), the reference took float64: the same numbers."""
    assert kernels.look_counts_moving(np.zeros((3, 4, 2)), np.zeros((4, 1, 2)), 1.0).dtype == kernels.LOOKS_DTYPE
    for seed in range(0, 60, 3):
        for want_avoid in (True, False):
            _same_bits(_run(CURRENT, seed, want_avoid, kernels.LOOKS_DTYPE), _run(REFERENCE, seed, want_avoid))


def test_what_a_method_does_not_use_is_left_out_and_the_rest_is_bit_for_bit():
    """SI and SE use the log avoids alone, MI-UCB the gain alone (the backends pass
    want_gain = not want_avoid): each wanted output is the full run's, bit for bit, and the
    other is zeros."""
    for seed in range(20):
        tr, own, pa, mates, noise_var, R, p_obstacle, r_obj = _problem(seed)
        cur, base, gain = reference_moving_base(mates, pa, tr, noise_var, p_obstacle, r_obj)
        d_lp, _ = reference_escort_moving(own, mates, pa, tr, noise_var, R, p_obstacle, r_obj, base, gain, True)
        _, d_gain = reference_escort_moving(own, mates, pa, tr, noise_var, R, p_obstacle, r_obj, base, gain, False)
        got = kernels.moving_base(mates, pa, tr, noise_var, p_obstacle, r_obj, want_avoid=True, want_gain=False)
        _same_bits(got, (cur, base, np.zeros_like(gain)))
        got = kernels.moving_base(mates, pa, tr, noise_var, p_obstacle, r_obj, want_avoid=False, want_gain=True)
        _same_bits(got, (np.zeros_like(cur), np.zeros_like(base), gain))
        got = kernels.escort_moving(own, mates, pa, tr, noise_var, R, p_obstacle, r_obj, base, gain, want_avoid=True,
                                    want_gain=False)
        _same_bits(got, (d_lp, np.zeros_like(d_gain)))
        got = kernels.escort_moving(own, mates, pa, tr, noise_var, R, p_obstacle, r_obj, base, gain, want_avoid=False,
                                    want_gain=True)
        _same_bits(got, (np.zeros_like(d_lp), d_gain))


def test_the_bench_problem_is_that_of_40ed1ff_bit_for_bit():
    """The bench's own numbers (3 escorts, K = 500, T = 20, 20 objects), through the planner's
    scorers: every scorer a Dec-CEM step builds, and its reward of the own samples."""
    from escortopt.rewards import MovingEscortScorer
    from escortopt.studies.bench import bench_context, moving_context, step_planner

    ctx = moving_context(bench_context())
    seen = []
    original = MovingEscortScorer.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        seen.append(self)
    MovingEscortScorer.__init__ = keep
    try:
        step_planner(ctx)()
    finally:
        MovingEscortScorer.__init__ = original
    assert len(seen) == 6
    rng = np.random.default_rng(5)
    R = ctx.config.sensor.range
    for sc in seen:
        mates, base, gain, _pa_xy = sc.state
        m = sc.model
        want = reference_moving_base(mates, sc.pa_P, sc.track, m.noise_std**2, m.p_obstacle, m.r_obj)
        _same_bits((base, gain), (want[1], np.zeros_like(want[2])))  # the planner's scorer state (SE: no gain)
        _same_bits(kernels.moving_base(mates, sc.pa_P, sc.track, m.noise_std**2, m.p_obstacle, m.r_obj), want)
        own = sc.pa_P[:, 0] + rng.normal(0, 8, sc.pa_P[:, 0].shape)  # poses about the PA's, among the objects
        args = (own, mates, sc.pa_P, sc.track, m.noise_std**2, R, m.p_obstacle, m.r_obj, want[1], want[2])
        _same_bits(kernels.escort_moving(*args), reference_escort_moving(*args))


DIGESTS = {
    7: "acc83e9a11096d31b052c927f707485a85c376af7f035a6f3759dfe752934ac7",
    13: "8bac73b783f572843f31e39db7dbd556150e9ff7080bc13c2055707e03566b36",
    21: "4553dd49bd857656d2ca31b188b06f99dfca7ca3c22f07b16f68221aa0daf81a",
}
"""sha256 of every output of :func:`_run` at 40ed1ff, per seed (want_avoid True)."""


def _digest(seed: int) -> str:
    h = hashlib.sha256()
    for a in _run(CURRENT, seed):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def pinned_digests() -> dict[int, str]:
    """:func:`_digest` of every seed of :data:`DIGESTS`, in a child process on the reference
    target (the kernels' bits follow the CPU numba compiles them for)."""
    code = ("import json; from tests.test_moving_kernels import DIGESTS, _digest; "
            "print(json.dumps({seed: _digest(seed) for seed in DIGESTS}))")
    out = subprocess.run([sys.executable, "-c", code], env=_pinned_env(), capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    return {int(seed): digest for seed, digest in json.loads(out.stdout.strip().splitlines()[-1]).items()}


@pytest.mark.parametrize("seed", sorted(DIGESTS))
def test_moving_kernels_digests_are_those_of_40ed1ff_on_the_reference_target(pinned_digests, seed):
    assert pinned_digests[seed] == DIGESTS[seed]
