"""Compiled (numba) kernels for the sampler's hot path.

They compute what the numpy functions of :mod:`escortopt.dynamics`,
:mod:`escortopt.belief` and :mod:`escortopt.satisfaction` compute -- those stay the
reference, and ``tests/test_kernels.py`` checks agreement to 1e-9 -- but in fused loops
that the compiler turns into SIMD code, with no temporary arrays.  What makes them
cheaper than the reference, and what each costs in accuracy:

**A vectorisable exp.** ``math.exp`` is a scalar libm call (about 5 ns here); LLVM cannot
vectorise a loop that calls it, and the SIMD maths library it would need (SVML) is not in
pip's llvmlite.  :func:`_exp_neg` computes ``exp(-z)`` on the only range the avoid terms
use, ``0 <= z <= PRUNE_Z``, as ``(e^{-c} e^{-(w - c)})^64`` with ``w = z / 64``,
``c = 0.3125`` and a degree-10 Chebyshev polynomial for the inner exponential: only
multiplies and adds, so the loops around it vectorise (under 1 ns a term).  Its relative
error is below ``EXP_REL_ERROR = 5e-14`` (2.1e-14 measured; tested on a dense grid).  A
log-avoid term ``log(1 - a e^{-z})`` then differs from the libm value by at most
``EXP_REL_ERROR * a / (1 - a)`` with ``a <= P_O``: 1e-12 for the default ``P_O = 0.95``.
As ``P_O`` approaches 1 the term itself becomes ill-conditioned (the same holds for the
reference at libm's own rounding), and the agreement with the numpy reference is only
this bound.

**Products, not sums of logs.** The avoid factors are multiplied and the logarithm taken
once per product (each factor is at least ``1 - P_O``; a product of at most
``_chunk(P_O)`` factors is flushed into the log sum, so it cannot underflow), so a term
costs one ``exp`` instead of ``exp`` and ``log1p``.

**Pruning bound.** A closed-form avoid term is ``log1p(-a exp(-z))`` with ``a < 1`` and
``z = d^2 / (2 (r_O^2 + s^2))``.  A term with ``z >= PRUNE_Z = 40`` is skipped; its
magnitude is below ``exp(-40) / (1 - P_O exp(-40)) < 4.3e-18``, so a trajectory of T steps
among N objects changes by less than ``T * N * 4.3e-18`` (1.7e-15 for T = N = 20).

**Culling far objects.** The samples are taken in blocks of ``BLOCK``; the bounding box
of a block's trajectories is computed once, and an object whose distance to the box
already puts every term past the pruning threshold (or every pose out of sensing range)
is skipped for the whole block.  It would have contributed exactly nothing; this only
saves the work, which matters with many objects.

**Full covariances** (the PA's reward on a belief with ``belief.negative_information``,
:meth:`escortopt.problem.PlanningContext.objective`).  :func:`pa_reward_full` is
:func:`pa_reward` for beliefs ``N(mu_i, S_i)``: the term is ``log(1 - amp_i exp(-z))`` with
``amp_i = P_O r_O^2 / sqrt(det B_i)``, ``B_i = r_O^2 I + S_i`` and ``z = e' B_i^-1 e / 2`` (both
precomputed per object), so the same exp, products and chunks apply (``amp_i <= P_O``
still, as ``det B_i >= r_O^4``), the per-term pruning tests the exact ``z`` (the same bound),
and the culling bounds ``z >= |e|^2 / (2 lambda_max(B_i))`` -- with a margin
(:data:`CULL_MARGIN`) over the rounding of ``z``, so that it still only saves work.

**Only what the own controls change, per CEM iteration.** :class:`EscortKernel` computes,
once per set of joint samples, the PA samples' terms under the current belief and under
the information the other escorts' samples predict; a call then re-evaluates only the
(sample, object) pairs that its own poses see (a third of them in the bench setting),
gathered into contiguous scratch so the factor loop stays vectorised.  An escort's own
poses stay within its speed times the horizon of where it is, so objects farther than
that plus the sensing range are never visited per iteration at all.

**Four chains at once.** The exp's polynomial is one long chain of dependent multiply-adds,
so a loop computing one factor per sample is bound by that chain's latency, not by the
arithmetic.  The factor loop takes four steps of t a pass (four independent chains) and
multiplies them into the product one at a time, in the order of t: the same rounding as
one step a pass, bit for bit (``tests/test_kernels.py``), at about half the time.  The
visit counts add four poses a pass the same way (their counts are whole numbers).

**The fixed part once, and sliced.** A scorer against the first k of the joint samples a
kernel was built for (MPPI re-scoring its plan against the first) is derived from it
(:meth:`EscortKernel.first`): every per-(object, sample) term is that sample's own, so it is
sliced; only the sums over the objects and the far objects' products, whose order of
adding depends on the shape and the blocks, are taken again.  The far objects' log avoid
under the current and under the others' information is summed in one pass, their factors
shared where the two agree for a whole block.

**Unicycle rollout without trig calls.** The heading is carried as ``(cos, sin)`` and
rotated by the half-step angle ``a = u dt / 2`` (whose sine, cosine and ``sin(a)/a`` are
short Taylor polynomials for ``|a| <= 1/2``, ``math`` calls above), so a step is about 30
multiplies and adds and no libm call.

**Samples innermost.** The compiled loops run over the K samples innermost: long,
branch-free loops that the compiler vectorises fully (a loop over the 20 time steps of
one trajectory would leave a scalar remainder of the expensive polynomial).  The public
functions take and return arrays shaped like the numpy functions' -- positions
``(K, T, 2)`` or ``(K, A, T, 2)``, means ``(N, 2)``, terms ``(K, A, N)`` -- but
:func:`rollout_positions` and :func:`stack_positions` return views of buffers whose
coordinate planes are ``(T, K)`` or ``(A, T, K)``, which the other functions take
without a copy (any other array is rearranged once).

Compiled on first use and cached on disk (``cache=True``).

**Layout.** One module per concern, each compiled file self-contained -- its compiled
functions call only compiled functions of its own file and read no constant of another
file, because numba's on-disk cache checks a function against its own source file only
(a compiled caller keeps a stale copy of a callee from another file after that file
changes; ``tests/test_caches.py`` enforces the rule):

* :mod:`.rollouts` -- the unicycle's and the bicycle's rollouts;
* :mod:`.avoid` -- avoid terms (the PA's reward: closed form, full covariance, exact),
  visit counts, and the (sample, object) pairs an escort plan changes;
* :mod:`.moving` -- moving objects (docs/model.md, Moving objects): the PA's time-indexed
  reward, the looks against the moving means and the escorts' forward-backward prediction,
  which runs over lanes: an object's (sample, object) pairs that look, 64 at a time (its
  copies of avoid's exp, factor and boxes are tested to be the same code);
* :mod:`.looks` -- the detection-aware prediction's corridor terms;
* :mod:`.escort` -- the escort rewards (:class:`EscortKernel`, :class:`DetectionKernel`)
  and the methods' reductions; a call composes the compiled steps of the others from
  Python (a few dispatches);
* :mod:`.layout` -- the coordinate planes (plain numpy).

This package re-exports every public name, so ``from escortopt.kernels import X`` and
``escortopt.kernels.X`` work for all of them.
"""

from .avoid import (
    BLOCK,
    CULL_MARGIN,
    EXP_REL_ERROR,
    PRUNE_Z,
    log_avoid_exact_predicted,
    log_avoid_exact_terms,
    log_avoid_nodes,
    log_avoid_terms,
    pa_reward,
    pa_reward_full,
    visit_counts,
    visit_counts_t,
)
from .counted import avoid_per_sample, causal_pairs
from .escort import KERNEL_CODES, MI_UCB_CODE, SE_CODE, SI_CODE, DetectionKernel, EscortKernel, kernel_code
from .layout import stack_positions
from .looks import looks_kernel
from .moving import LOOKS_DTYPE, escort_moving, look_counts_moving, moving_base, moving_pa_positions, pa_reward_moving
from .rollouts import bicycle_positions, rollout_positions

__all__ = [
    "BLOCK",
    "CULL_MARGIN",
    "EXP_REL_ERROR",
    "KERNEL_CODES",
    "LOOKS_DTYPE",
    "MI_UCB_CODE",
    "PRUNE_Z",
    "SE_CODE",
    "SI_CODE",
    "DetectionKernel",
    "EscortKernel",
    "avoid_per_sample",
    "bicycle_positions",
    "causal_pairs",
    "escort_moving",
    "kernel_code",
    "log_avoid_exact_predicted",
    "log_avoid_exact_terms",
    "log_avoid_nodes",
    "log_avoid_terms",
    "look_counts_moving",
    "looks_kernel",
    "moving_base",
    "moving_pa_positions",
    "pa_reward",
    "pa_reward_full",
    "pa_reward_moving",
    "rollout_positions",
    "stack_positions",
    "visit_counts",
    "visit_counts_t",
]
