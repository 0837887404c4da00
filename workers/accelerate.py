"""Safe extrapolation of the radiosity iteration, and an honest error bound.

Both Jacobi and in-place Gauss-Seidel are affine maps ``B -> c + G B`` with a
non-negative iteration matrix G (rho >= 0, weights >= 0).  Starting from
B_0 = E the changes ``D_k = B_k - B_{k-1} = G D_{k-1}`` are non-negative and
the sequence rises monotonically to the solution B*.  For two consecutive
changes the Collatz-Wielandt ratios

    lo = min_i D_k,i / D_{k-1},i      hi = max_i D_k,i / D_{k-1},i

bound G on the cone spanned by D: ``lo D_k <= G D_k <= hi D_k`` (G >= 0
preserves the inequality that holds for D_{k-1}), hence, summing the geometric
series of the remaining changes,

    lo/(1-lo) D_k  <=  B* - B_k  <=  hi/(1-hi) D_k.

The lower side is a safe extrapolation: ``B' = B_k + lo/(1-lo) D_k`` still lies
below B*, the iteration from B' still rises monotonically, and the fixed point
is untouched, so the answer does not change, only the number of sweeps (a
closed furnace with rho = 0.999 needs about 5000 plain sweeps and 2 with this).
The upper side bounds the remaining error, much more tightly than the
contraction factor alone wherever the slow modes are not excited.
"""

import numpy as np


def ratio_bounds(delta_prev, delta, noise):
    """(lo, hi) Collatz-Wielandt ratios of ``delta`` over ``delta_prev``, both (N, 3).

    Returns None when the monotone regime does not hold: a change below
    ``-noise`` (float round-off is allowed for), or no positive change left.
    ``hi`` is ``inf`` where a component grew from zero.
    """
    if delta.size == 0 or delta.min() < -noise or delta_prev.min() < -noise:
        return None
    prev = np.maximum(delta_prev, 0.0)
    cur = np.maximum(delta, 0.0)
    live = prev > noise
    if not live.any():
        return None
    ratio = cur[live] / prev[live]
    lo = float(ratio.min())
    hi = float(ratio.max())
    # a component that was (numerically) still and now moves: no finite upper ratio
    if np.any(cur[~live] > noise):
        hi = float("inf")
    return lo, hi


def extrapolate(b, delta, lo):
    """``B + lo/(1-lo) D``: the largest step along D that provably stays below B*."""
    if not 0.0 < lo < 1.0:
        return b
    return b + (lo / (1.0 - lo)) * delta


def remaining_error(delta, lo_used, hi):
    """Upper bound on ``max |B* - B|`` after extrapolating by ``lo_used`` (0: none)."""
    if not hi < 1.0:
        return float("inf")
    c = hi / (1.0 - hi) - (lo_used / (1.0 - lo_used) if 0.0 < lo_used < 1.0 else 0.0)
    return float(np.abs(delta).max()) * max(c, 0.0)


def anderson_mix(xs, fs):
    """Anderson mixing: the next iterate from the last m + 1 iterates and their residuals.

    For a fixed-point map S, with ``x_i`` the iterates and ``f_i = S(x_i) - x_i``
    their residuals, each channel k gets the coefficients

        gamma = argmin || f_m - dF gamma ||_2,   dF = [f_1 - f_0, ..., f_m - f_{m-1}]

    and the next iterate ``S(x_m) - dG gamma`` with ``dG`` the differences of
    ``S(x_i) = x_i + f_i``.  For a linear map this is GMRES on ``(I - G) x = c``
    restarted every m + 1 sweeps, so it converges in fewer sweeps than the
    plain iteration wherever the slow modes are more than one (the living
    room: a rate of about 0.6 a sweep with several modes near it, where the
    one-mode extrapolation above finds ``lo`` near 0).  The fixed point is
    unchanged; monotonicity is not kept.

    Parameters
    ----------
    xs, fs : lists of (N, 3) float64, oldest first, same length (>= 1)

    Returns
    -------
    (N, 3) float64, the next iterate.
    """
    g = xs[-1] + fs[-1]
    if len(xs) < 2:
        return g
    out = g.copy()
    for k in range(g.shape[1]):
        dF = np.stack([fs[i + 1][:, k] - fs[i][:, k] for i in range(len(fs) - 1)], axis=1)
        dG = np.stack([xs[i + 1][:, k] + fs[i + 1][:, k] - xs[i][:, k] - fs[i][:, k] for i in range(len(fs) - 1)], axis=1)
        # the small normal equations, solved with a pseudo-inverse: columns of
        # dF become dependent as the iteration converges (or a channel is dark)
        gram = dF.T @ dF
        if not np.any(gram):
            continue
        gamma = np.linalg.pinv(gram, rcond=1e-12, hermitian=True) @ (dF.T @ fs[-1][:, k])
        out[:, k] -= dG @ gamma
    return out
