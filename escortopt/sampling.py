"""Standard normal draws for the samplers: the ziggurat method, compiled.

Every CEM iteration draws K x T normals (10,000 in the bench setting) and numpy's
``Generator.standard_normal`` costs about 10 ns a draw on this machine kind -- a fifth of
a Dec-CEM step once the rewards are compiled.  :func:`standard_normal` draws the same
distribution from the same ``Generator``'s raw 64-bit output with Marsaglia and Tsang's
ziggurat (256 layers, 52-bit mantissa, as numpy's own), split into a branch-free pass
(about 99% of draws are accepted there; the sign is a factor of +-1, since a branch on a
random bit is mispredicted half the time: 2.6x faster) and a scalar pass for the rest (the
wedges and the tail beyond ``R``), which takes its extra random bits from the same
generator.  :func:`clipped_gaussian` draws and clips in one compiled call.  The method is
exact: no approximation of the normal is involved, only the resolution of 52-bit uniforms.
``tests/test_sampling.py`` checks the distribution (Kolmogorov-Smirnov, moments, the tail
and every layer's mass).

The draws are a deterministic function of the generator's state, so a seeded run repeats
exactly; they are not numpy's own sequence.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

R = 3.6541528853610088
"""Right edge of the widest layer; beyond it is the tail."""
V = 0.00492867323399
"""Area of every layer (the base layer's includes the tail)."""
_M = float(2**52)


def _tables(n: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, w, f): acceptance thresholds (uint64), widths per unit of the 52-bit integer,
    and f(x) = exp(-x^2/2) at each layer's right edge (Marsaglia & Tsang, 2000)."""
    def f(x):
        return math.exp(-0.5 * x * x)
    k, w, fv = np.zeros(n, np.uint64), np.zeros(n), np.zeros(n)
    d = t = R
    q = V / f(d)
    k[0], k[1] = np.uint64((d / q) * _M), 0
    w[0], w[n - 1] = q / _M, d / _M
    fv[0], fv[n - 1] = 1.0, f(d)
    for i in range(n - 2, 0, -1):
        d = math.sqrt(-2.0 * math.log(V / d + f(d)))
        k[i + 1] = np.uint64((d / t) * _M)
        t = d
        fv[i] = f(d)
        w[i] = d / _M
    return k, w, fv


_K, _W, _F = _tables()
_MASK = np.uint64(2**52 - 1)


@njit(cache=True)
def _uniform(bits):
    """A uniform double in (0, 1] from 64 random bits."""
    return ((bits >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _fast(raw, out, ok, k, w):
    """The rectangle part of the ziggurat for every draw; ok marks the accepted ones."""
    for j in range(out.shape[0]):
        bits = raw[j]
        idx = bits & np.uint64(255)
        rabs = (bits >> np.uint64(9)) & _MASK
        x = np.float64(np.int64(rabs)) * w[idx]
        # the sign as a factor of +-1 (exact): a branch on a random bit is mispredicted half the time
        out[j] = x * (1.0 - 2.0 * np.float64((bits >> np.uint64(8)) & np.uint64(1)))
        ok[j] = rabs < k[idx]


@njit(cache=True)
def _slow(raw, out, ok, spare, k, w, f):
    """Finish the draws the rectangles rejected, with bits from spare; returns how many
    spare words were used, or -1 when they ran out (the caller retries with more)."""
    s = 0
    n_spare = spare.shape[0]
    for j in range(out.shape[0]):
        if ok[j]:
            continue
        bits = raw[j]
        while True:
            idx = bits & np.uint64(255)
            rabs = (bits >> np.uint64(9)) & _MASK
            neg = (bits >> np.uint64(8)) & np.uint64(1)
            x = np.float64(np.int64(rabs)) * w[idx]
            if rabs < k[idx]:
                out[j] = -x if neg else x
                break
            if idx == 0:  # the tail beyond R (Marsaglia's method)
                while True:
                    if s + 2 > n_spare:
                        return -1
                    xx = -math.log(_uniform(spare[s])) / R
                    yy = -math.log(_uniform(spare[s + 1]))
                    s += 2
                    if yy + yy > xx * xx:
                        break
                out[j] = -(R + xx) if neg else R + xx
                break
            if s + 2 > n_spare:
                return -1
            if f[idx] + _uniform(spare[s]) * (f[idx - 1] - f[idx]) < math.exp(-0.5 * x * x):  # under the wedge
                s += 1
                out[j] = -x if neg else x
                break
            bits = spare[s + 1]  # rejected: start again with fresh bits
            s += 2
    return s


@njit(cache=True)
def _draw(raw, spare, out, ok):
    """Both passes over raw (n,) into out; returns -1 when spare ran out (nothing else
    is reliable then)."""
    _fast(raw, out, ok, _K, _W)
    return _slow(raw, out, ok, spare, _K, _W, _F)


def _normals(rng: np.random.Generator, n: int, spare: int | None) -> np.ndarray:
    raw = rng.bit_generator.random_raw(n)
    out, ok = np.empty(n), np.empty(n, dtype=np.bool_)
    n_spare = 64 + n // 16 if spare is None else max(1, int(spare))
    while _draw(raw, rng.bit_generator.random_raw(n_spare), out, ok) < 0:
        n_spare *= 4  # (about 1% of draws need spare words; running out is very rare)
    return out


def standard_normal(rng: np.random.Generator, shape, spare: int | None = None) -> np.ndarray:
    """Standard normal draws of the given shape from ``rng`` (see the module docstring).

    ``spare``: raw words drawn up front for the scalar pass (default ``64 + n/16``; about
    ``0.012 n`` are needed); more are drawn when they run out."""
    return _normals(rng, int(np.prod(shape)), spare).reshape(shape)


@njit(cache=True)
def _affine_clip(Z, mean, std, lower, upper):
    for k in range(Z.shape[0]):
        for t in range(Z.shape[1]):
            Z[k, t] = min(max(mean[t] + std[t] * Z[k, t], lower[t]), upper[t])


@njit(cache=True)
def _draw_clipped(raw, spare, out, ok, mean, std, lower, upper):
    """:func:`_draw` into out (n D,), then :func:`_affine_clip` of out as (n, D) (one call,
    not two); -1 when spare ran out, as _draw (out is not reliable then)."""
    s = _draw(raw, spare, out, ok)
    if s >= 0:
        _affine_clip(out.reshape((out.shape[0] // mean.shape[0], mean.shape[0])), mean, std, lower, upper)
    return s


def _flat_bound(bound, shape) -> np.ndarray:
    """A bound broadcast to ``shape``, flattened (a fresh array: cheaper than numpy's
    ``broadcast_to`` and a copy, which cost 5 us a call, twice per draw of samples)."""
    out = np.empty(shape)
    out[...] = bound
    return out.reshape(-1)


def clipped_gaussian(rng: np.random.Generator, mean: np.ndarray, std: np.ndarray, n: int, lower,
                     upper) -> np.ndarray:
    """n draws of N(mean, diag(std^2)) (mean, std: any shape, e.g. (T, nu)), each entry
    clipped to [lower, upper] (broadcast to mean's shape): the samplers' control
    sequences, (n, *mean.shape)."""
    mean, std = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
    shape = mean.shape
    lo, hi = _flat_bound(lower, shape), _flat_bound(upper, shape)
    size = n * mean.size
    if size == 0:  # (no draws; the spare words are taken from rng as _normals takes them)
        _normals(rng, 0, None)
        return np.empty((n, *shape))
    # _normals' draws (the same words from rng), clipped in the same compiled call
    raw = rng.bit_generator.random_raw(size)
    Z, ok = np.empty(size), np.empty(size, dtype=np.bool_)
    n_spare = 64 + size // 16
    m, sd = np.ascontiguousarray(mean.reshape(-1)), np.ascontiguousarray(std.reshape(-1))
    while _draw_clipped(raw, rng.bit_generator.random_raw(n_spare), Z, ok, m, sd, lo, hi) < 0:
        n_spare *= 4
    return Z.reshape((n, *shape))


def colored_scales(beta: float, n: int) -> tuple[np.ndarray, float]:
    """The amplitude of each rfft frequency of a length-n series with power spectrum
    1/f^beta (the zero frequency at the lowest, 1/n, as Timmer and Koenig's), and the
    series' standard deviation before normalising (colorednoise's ``sigma``)."""
    f = np.fft.rfftfreq(n)
    f[0] = 1.0 / n
    s = f ** (-beta / 2.0)
    w = s[1:].copy()
    w[-1] *= (1 + n % 2) / 2.0  # the Nyquist frequency (even n) counts once
    return s, 2.0 * float(np.sqrt(np.sum(w**2))) / n


def colored_from_white(beta: float, n: int, real: np.ndarray, imag: np.ndarray) -> np.ndarray:
    """Gaussian noise of unit variance with power spectrum 1/f^beta along the last axis
    (length n), from standard normals ``real`` and ``imag`` (..., n // 2 + 1): each
    frequency's real and imaginary part (Timmer and Koenig 1995; the same arithmetic as
    the ``colorednoise`` package's ``powerlaw_psd_gaussian`` with fmin = 0)."""
    s, sigma = colored_scales(beta, n)
    sr, si = real * s, imag * s
    if n % 2 == 0:  # the Nyquist coefficient of an even length is real
        si[..., -1] = 0.0
        sr[..., -1] *= np.sqrt(2.0)
    si[..., 0] = 0.0  # so is the mean's
    sr[..., 0] *= np.sqrt(2.0)
    return np.fft.irfft(sr + 1j * si, n=n, axis=-1) / sigma


def colored_variance(beta: float, n: int) -> float:
    """The variance of every step of :func:`colored_noise` of length n: 1 plus the zero
    frequency's share, which the normalisation leaves out (as colorednoise's does):
    1 + s_0^2 / (2 sum_{f>0} w_f^2), e.g. 1.36 for beta = 2 over 8 steps."""
    if beta == 0 or n < 2:
        return 1.0
    s, sigma = colored_scales(beta, n)
    return 1.0 + 2.0 * s[0] ** 2 / (n * sigma) ** 2


def colored_noise(rng: np.random.Generator, beta: float, shape) -> np.ndarray:
    """Gaussian noise of the given shape, zero mean, correlated along the LAST axis with
    power spectrum 1/f^beta (0: white, 1: pink, 2: brown), normalised as the
    ``colorednoise`` package does (so as iCEM's reference code samples: each step's
    variance is :func:`colored_variance`, slightly above 1); the white normals are this
    module's ziggurat draws.  A series of length 1 is white."""
    shape = tuple(int(d) for d in np.atleast_1d(shape))
    n = shape[-1]
    if beta == 0 or n < 2:
        return standard_normal(rng, shape)
    half = (*shape[:-1], n // 2 + 1)
    return colored_from_white(beta, n, standard_normal(rng, half), standard_normal(rng, half))


def clipped_colored_gaussian(rng: np.random.Generator, mean: np.ndarray, std: np.ndarray, n: int, lower, upper,
                             beta: float) -> np.ndarray:
    """n samples (n, T, nu) of mean + std x noise, clipped to [lower, upper], the noise
    of each control correlated over the T steps with power spectrum 1/f^beta
    (:func:`colored_noise`); beta = 0 is :func:`clipped_gaussian`'s distribution."""
    mean, std = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
    T, nu = mean.shape
    lo, hi = _flat_bound(lower, mean.shape), _flat_bound(upper, mean.shape)
    Z = np.ascontiguousarray(colored_noise(rng, beta, (n, nu, T)).transpose(0, 2, 1)).reshape(n, T * nu)
    _affine_clip(Z, mean.reshape(-1), std.reshape(-1), lo, hi)
    return Z.reshape(n, T, nu)
