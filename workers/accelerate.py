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

The propagation loop (``pipeline.stages.propagation.iterate``) takes one of
two accelerators with the same protocol: :class:`Extrapolation` (the ratio
bounds, and the jump when ``extrapolate`` is on) or :class:`AndersonMixing`.
"""

from typing import NamedTuple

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


def error_scale(b, emit):
    """What the error bound is relative to: the brightest reflected radiosity, max |B - E|.

    Relative to max |B| the bound would be relative to the lights: in the
    Cornell box the light's B is over a hundred times the brightest wall's,
    and a bound of 1e-3 of it would leave the walls about 1% short of the
    converged answer.  The emitted part E is exact from the first sweep;
    what the iteration still changes is the reflected part.  Falls back to
    max |B| where nothing reflects.  ``b``, ``emit``: (N, 3).
    """
    if len(b) == 0:
        return 0.0
    top = float(np.abs(b - emit).max())
    return top if top > 0 else float(np.abs(b).max())


def contraction_bound(rel, q):
    """``q/(1-q) rel``: the remaining error after a sweep that changed B by ``rel``, for a q-contraction.

    ``||B* - B_i|| <= q/(1-q) ||B_i - B_{i-1}||``: for rho near 1 the last
    change alone underestimates the remaining error by 1/(1-rho), so the
    stopping rule is on a bound, not on it.
    """
    return rel * q / (1.0 - q) if q < 1.0 else float("inf")


class Observed(NamedTuple):
    """What an accelerator makes of a sweep: the error bound, the fields it adds to the history, the log's note."""

    bound: float
    record: dict
    note: str


class Extrapolation:
    """The plain iteration, its error bound tightened by the ratio bounds; with ``extrapolate``, the safe jump.

    The propagation loop calls :meth:`resume` once, then for every sweep
    ``S`` from iterate x: :meth:`observe` (x, S(x)), then :meth:`next_iterate`
    and :meth:`checkpoint`.  :attr:`answer` is what the job writes.
    """

    def __init__(self, extrapolate):
        self.extrapolate = bool(extrapolate)
        self.delta_prev = None
        self.answer = None

    def resume(self, b, state):
        """Start from iterate ``b`` and a checkpoint's arrays ``state`` (``{}`` for none); returns the iterate."""
        self.delta_prev = state.get("delta_prev")
        self.answer = b
        return b

    def observe(self, x, s, f, top, bound):
        """Take the sweep ``s = S(x)``, ``f = s - x``, relative to ``top`` (:func:`error_scale`)."""
        b = s
        lo = hi = used = None
        ratios = ratio_bounds(self.delta_prev, f, 1e-13 * top) if self.delta_prev is not None else None
        if ratios is not None:
            lo, hi = ratios
            used = lo if self.extrapolate and 0.0 < lo < 1.0 else 0.0
            if top > 0:
                bound = min(bound, remaining_error(f, used, hi) / top)
            if used:
                b = extrapolate(b, f, used)
        # after a jump the next change is no longer G times this one: skip a sweep
        self.delta_prev = None if used else f
        self.answer = b
        note = (f"  ratios [{lo:.4f}, {hi:.4f}]" if lo is not None else "") + ("  extrapolated" if used else "")
        return Observed(bound, {"ratio_lo": lo, "ratio_hi": hi, "extrapolated": bool(used)}, note)

    def next_iterate(self, converged):
        return self.answer

    def checkpoint(self, converged):
        """The arrays a checkpoint holds to resume bit for bit: the iterate, and the last change if it is used next."""
        return {"b": self.answer} if self.delta_prev is None else {"b": self.answer, "delta_prev": self.delta_prev}


class AndersonMixing:
    """Anderson mixing of depth ``depth`` (:func:`anderson_mix`), with the protocol of :class:`Extrapolation`.

    Each sweep maps the mixed iterate x to S(x); the error bound is the
    contraction bound on S(x), ``q/(1-q) |S(x) - x|``, so the stopping rule
    stays honest, and the answer written is S(x) itself, never a mixture.
    Every checkpoint holds the next iterate and the last depth + 1 pairs
    (x, S(x)); the residuals are recomputed from them with the very same
    subtraction, so a resumed job continues bit for bit as an uninterrupted
    one would.
    """

    def __init__(self, depth):
        self.depth = int(depth)
        self.xs, self.gs, self.fs = [], [], []
        self.answer = None
        self._next = None

    def resume(self, b, state):
        count = 0
        while f"x{count}" in state:
            count += 1
        self.xs = [state[f"x{i}"] for i in range(count)]
        self.gs = [state[f"g{i}"] for i in range(count)]  # S(x) of each x in xs
        self.fs = [g - x for x, g in zip(self.xs, self.gs)]
        self.answer = self.gs[-1] if self.gs else b  # S(x) of the last sweep: what the job writes
        self._next = b
        return b

    def observe(self, x, s, f, top, bound):
        change = float(np.abs(f).max()) if len(f) else 0.0
        # restart the mixing when the residual grew: the history no longer
        # describes the map near the iterate
        if self.fs and change > float(np.abs(self.fs[-1]).max()):
            self.xs, self.gs, self.fs = [], [], []
        keep = self.depth + 1
        self.xs, self.gs, self.fs = (self.xs + [x])[-keep:], (self.gs + [s])[-keep:], (self.fs + [f])[-keep:]
        self.answer = s
        mixed = len(self.xs) - 1
        record = {"ratio_lo": None, "ratio_hi": None, "extrapolated": False, "mixed": mixed}
        return Observed(bound, record, f"  mixing {mixed}")

    def next_iterate(self, converged):
        self._next = self.answer if converged else anderson_mix(self.xs, self.fs)
        return self._next

    def checkpoint(self, converged):
        arrays = {"b": self._next}
        if not converged:
            arrays.update({f"x{i}": x for i, x in enumerate(self.xs)})
            arrays.update({f"g{i}": g for i, g in enumerate(self.gs)})
        return arrays


def accelerator(anderson, extrapolate):
    """The accelerator of ``[propagation] anderson`` (depth, 0 for none) and ``extrapolate`` (bool)."""
    return AndersonMixing(anderson) if anderson else Extrapolation(extrapolate)
