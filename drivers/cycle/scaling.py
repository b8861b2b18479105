"""Time scaling of a planned target sequence: holds, stops and the feed override along the path.

The streamer does not index the target array by cycle directly: it advances a fractional index
``u`` by a rate ``r`` per cycle and sends the path at ``u``, rounded to absolute counts. ``r = 1``
on integral ``u`` reproduces the planned samples exactly. Between samples the path is the cubic
Hermite curve through them with central-difference tangents (Catmull–Rom): it passes through every
sample, and its velocity is continuous, so a rate other than 1 does not add the acceleration
spikes a polyline would. It leaves the polyline by an eighth of the planned second difference
where that changes slowly (4/27 of it at most): half a count on the reference gantry at a_max.

A hold, abort, fault or halt sets the goal to 0, an override to P/100 ∈ [0, :attr:`rate_max`].
The rate follows its goal with a bounded slope ``ρ = Δr`` per cycle and a bounded change of that
slope ``σ = Δρ`` per cycle. With q(u) the path, per axis

    v = r·q',   a = r²·q'' + ρ·q',   j = r³·q''' + 3·r·ρ·q'' + σ·q'

so ``|ρ·q'|`` is held to the acceleration left after the path's own ``r²·q''`` (where it adds
to the ramp's), and ``|σ·q'|`` to the jerk left after the path's own (at most ``r³·j_max`` below
rate 1, from :func:`own_jerk_share`) and ``3·r·ρ·q''``. Each budget is floored at
``MIN_BUDGET`` of its limit so a stop always progresses. Without ``j_max`` the slope may change
at once (acceleration-limited ramps only).

Above rate 1 the path is faster than planned. :func:`rate_envelope` is the largest rate each
sample allows — velocity at its limit (less half a per cent), the path's own acceleration and jerk at :data:`OWN_ACC`
and :data:`OWN_JERK` of theirs (the rest is the ramp's) — lowered ahead of every slower place by
the distance a ramp needs to come down to it; the goal is capped by it at every cycle.
"""
from __future__ import annotations

import math
import threading

import numpy as np

MIN_BUDGET = 0.05
#: the highest feed override a stream takes (150 %)
RATE_MAX = 1.5
#: above rate 1: the share of each limit the path's own velocity / acceleration / jerk may take
OWN_VEL = 0.995
OWN_ACC = 0.8
OWN_JERK = 0.6
#: the share of the slope's change per cycle a ramp plans its braking with (the rest absorbs
#: the change of that budget along the path while it brakes)
BRAKE_MARGIN = 0.75
#: the samples over which the envelope estimates a derivative (rounded samples are noisy)
STRIDE = 8


def rate_envelope(targets: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                  j_max: np.ndarray | None, cycle_s: float, rate_max: float) -> np.ndarray:
    """Largest rate at each sample, shape (n,), in [1, ``rate_max``].

    targets : ndarray, shape (n, m), int64 counts, one row per cycle
    v_max, a_max, j_max : ndarray, shape (m,), counts/s, counts/s², counts/s³ (j_max optional)

    The path's derivatives come from differences over :data:`STRIDE` samples (a second
    difference of rounded counts is ±1 count, as large as the planned one). The local cap is
    lowered ahead of each slower sample by the rate a ramp at the slowest slope of the
    rate-above-1 region gives up per sample, and by the samples its slope needs to build up.
    """
    q = np.asarray(targets, dtype=np.float64)
    n = q.shape[0]
    cap = np.full(n, float(rate_max))
    if n < 2 or rate_max <= 1.0:
        return np.minimum(cap, 1.0)
    dt = cycle_s
    v = np.asarray(v_max, float) * dt
    a = np.asarray(a_max, float) * dt * dt
    w = min(STRIDE, max(1, (n - 1) // 3))
    pad = np.vstack([q[:1].repeat(2 * w, 0), q, q[-1:].repeat(3 * w, 0)])
    s = 2 * w
    # velocity: the steps on either side (rounding is ±1 count of hundreds)
    d1 = np.maximum(np.abs(pad[s + 1:s + 1 + n] - pad[s:s + n]),
                    np.abs(pad[s:s + n] - pad[s - 1:s - 1 + n]))
    # a difference over w samples averages the acceleration over them: its largest value
    # within w either side is the sample's own (an acceleration that steps is not missed)
    d2 = _window_max(np.abs(pad[s + w:s + w + n] - 2 * pad[s:s + n] + pad[s - w:s - w + n])
                     / (w * w), w)
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.minimum(cap, np.min(np.where(d1 > 0, OWN_VEL * v / d1, np.inf), axis=1))
        cap = np.minimum(cap, np.min(np.where(d2 > 0, np.sqrt(OWN_ACC * a / d2), np.inf), axis=1))
        if j_max is not None:
            jj = np.asarray(j_max, float) * dt ** 3
            d3 = _window_max(np.abs(pad[s + 2 * w:s + 2 * w + n] - 3 * pad[s + w:s + w + n]
                                    + 3 * pad[s:s + n] - pad[s - w:s - w + n]) / w ** 3, 2 * w)
            cap = np.minimum(cap, np.min(np.where(d3 > 0, np.cbrt(OWN_JERK * jj / d3), np.inf),
                                         axis=1))
    cap = np.clip(cap, 1.0, rate_max)
    # the slowest ramp anywhere above rate 1: |q'| ≤ v/r there, so the slope budget
    # (1 − OWN_ACC)·a/|q'| is at least (1 − OWN_ACC)·a·r/v ≥ (1 − OWN_ACC)·a/v
    rho = (1.0 - OWN_ACC) * float(np.min(a / v))
    per_sample = rho / rate_max  # Δr per sample when u advances up to rate_max a cycle
    k = np.arange(n, dtype=np.float64)
    env = np.minimum.accumulate((cap + per_sample * k)[::-1])[::-1] - per_sample * k
    if j_max is not None:
        # the slowest slope change above rate 1, half the jerk left to the ramp (the rest is
        # its 3·r·ρ·q'' term)
        sigma = 0.5 * (1.0 - OWN_JERK) * float(np.min(jj / v))
        lead = int(math.ceil(rate_max * 2.0 * rho / sigma)) + 1
        env = _window_min(env, lead)
    return np.clip(env, 1.0, rate_max)


def own_jerk_share(targets: np.ndarray, j_max: np.ndarray, cycle_s: float) -> np.ndarray:
    """The path's own jerk at rate 1 as a share of the limit, per sample, shape (n,), in [0, 1].

    targets : ndarray, shape (n, m), int64 counts; j_max : ndarray, shape (m,), counts/s³.
    From third differences over :data:`STRIDE` samples (the largest of the windows touching
    the sample), so the rounding of the counts reads as a few per cent, never as a full limit.
    """
    q = np.asarray(targets, dtype=np.float64)
    n = q.shape[0]
    if n < 4:
        return np.ones(n)
    w = min(STRIDE, max(1, (n - 1) // 3))
    d3 = np.abs(q[3 * w:] - 3 * q[2 * w:n - w] + 3 * q[w:n - 2 * w] - q[:n - 3 * w]) / w ** 3
    share = (d3 / (np.asarray(j_max, float) * cycle_s ** 3)).max(axis=1)
    out = np.zeros(n)
    for lag in range(3 * w + 1):  # every sample the window covers
        seg = out[lag:lag + share.shape[0]]
        np.maximum(seg, share[:seg.shape[0]], out=seg)
    return np.clip(out, 0.0, 1.0)


def _window_max(x: np.ndarray, half: int) -> np.ndarray:
    """out[k] = max(x[k − half : k + half + 1]) per row (shape (n, m)), the ends clamped."""
    n = x.shape[0]
    out = x.copy()
    for lag in range(1, half + 1):
        np.maximum(out[lag:], x[:n - lag], out=out[lag:])
        np.maximum(out[:n - lag], x[lag:], out=out[:n - lag])
    return out


def _window_min(x: np.ndarray, width: int) -> np.ndarray:
    """out[k] = min(x[k : k + width]) (the tail repeats the last value), by doubling."""
    out = x.copy()
    span = 1
    while span < width:
        step = min(span, width - span)
        shifted = np.concatenate([out[step:], np.full(step, out[-1])])
        np.minimum(out, shifted, out=out)
        span += step
    return out


class PathScaler:
    """Iterates a planned target array under a variable rate.

    Parameters
    ----------
    targets : ndarray, shape (n, m), int64 — absolute counts per cycle per axis
    a_max : ndarray, shape (m,) — counts/s² per axis
    cycle_s : float — seconds per cycle
    v_max : ndarray, shape (m,), optional — counts/s per axis (needed above rate 1)
    j_max : ndarray, shape (m,), optional — counts/s³ per axis (None: no jerk limit)
    rate_max : float — the highest goal an override may set (1 without ``v_max``)
    """

    def __init__(self, targets: np.ndarray, a_max: np.ndarray, cycle_s: float, *,
                 v_max: np.ndarray | None = None, j_max: np.ndarray | None = None,
                 rate_max: float = 1.0):
        self.targets = np.ascontiguousarray(targets, dtype=np.int64)
        self.n = int(self.targets.shape[0])
        self.m = int(self.targets.shape[1])
        self._tf = self.targets.astype(np.float64)
        self._a = np.asarray(a_max, dtype=np.float64) * cycle_s * cycle_s  # counts/cycle²
        self._j = None if j_max is None else np.asarray(j_max, dtype=np.float64) * cycle_s ** 3
        # The cycle thread reads rows through flat memoryviews: a slice's ``tolist()`` gives
        # Python ints/floats directly (no per-row ndarray, no numpy scalars, no extra copy of
        # the whole plan); the arithmetic below is the same IEEE double sequence as numpy's.
        self._flat = self.targets.reshape(-1).data
        self._flat_f = self._tf.reshape(-1).data
        self._a_list = self._a.tolist()
        self._j_list = None if self._j is None else self._j.tolist()
        self.rate_max = float(rate_max) if v_max is not None else 1.0
        self._envelope: np.ndarray | None = None
        #: the path's own jerk share at rate 1 per sample (its r³ multiple is the path's part)
        self._own_j = None if j_max is None else \
            own_jerk_share(self.targets, np.asarray(j_max), cycle_s)
        #: the rate envelope above 1 is made on the first goal above 1 (:meth:`prepare_rate`)
        self._limits = (v_max, a_max, j_max, cycle_s)
        self._building = False
        self.u = 0.0
        self.r = 1.0
        self.rho = 0.0  # Δr of the last cycle
        self.goal = 1.0
        self.emitted_end = False  # the last output row was the final sample

    @property
    def at_end(self) -> bool:
        return self.emitted_end

    @property
    def standstill(self) -> bool:
        return self.r == 0.0 and self.goal == 0.0

    def prepare_rate(self, goal: float) -> None:
        """Make the rate envelope now, if a goal above 1 needs it (any thread but the cycle
        thread's: 0.27 s for 300 000 rows). Until it exists the cap is 1. One reference store;
        the result stays an array (no list of a whole plan is built while the cycle thread
        needs the GIL)."""
        if goal > 1.0 and self.rate_max > 1.0 and self._envelope is None:
            v_max, a_max, j_max, cycle_s = self._limits
            self._envelope = rate_envelope(
                self.targets, np.asarray(v_max), np.asarray(a_max),
                None if j_max is None else np.asarray(j_max), cycle_s, self.rate_max)

    def prepare_rate_soon(self) -> threading.Thread | None:
        """Make the rate envelope in a thread of its own, started now (once): a stream that may
        get an override above 100 % has it ready by the time an operator asks, and no request
        waits for it. Returns the thread (None: nothing to make)."""
        if self.rate_max <= 1.0 or self._envelope is not None or self._building:
            return None
        self._building = True
        t = threading.Thread(target=self.prepare_rate, args=(self.rate_max,),
                             name="drivers-rate-envelope", daemon=True)
        t.start()
        return t

    def set_goal(self, goal: float) -> None:
        """The rate to reach: 0 (stop), 1 (as planned), up to :attr:`rate_max` (capped by the
        envelope once :meth:`prepare_rate` has made it)."""
        self.goal = min(max(float(goal), 0.0), self.rate_max)

    def cap(self) -> float:
        """The highest rate the path allows where it stands now (1 without an envelope)."""
        env = self._envelope
        if env is None:
            return 1.0
        return float(env[min(int(self.u), self.n - 1)])

    @property
    def target(self) -> float:
        """The rate the scaler is heading for now: the goal, capped where the path is at a limit."""
        g = self.goal
        return g if g <= 1.0 else min(g, self.cap())

    def _budgets(self, k: int, direction: float, r_hi: float) -> tuple[float, float]:
        """(largest |ρ|, largest |Δρ|) per cycle the axis limits allow at segment k.

        Per axis with d = q[k+1] − q[k] and dd the larger of the second differences at k and
        k+1 (the samples the curve between k and k+1 depends on; clamped at the ends):

        * slope: max(a − r²·max(0, direction·sign(d)·dd), floor) / |d| (the floor
          MIN_BUDGET·a when slowing down, so a stop always progresses; 0 when speeding up,
          which then waits for the path's own acceleration to leave room), and at most
          what leaves half the jerk budget to the slope's change: 3·r·|ρ|·|dd| ≤ J/2;
        * change of slope: max(J/2, MIN_BUDGET·j) / |d| with J = j·(1 − own), own the path's
          own jerk share at rate 1 (:func:`own_jerk_share`) times r³, r taken as ``r_hi`` (the
          higher of the rate and its goal, so the budget does not shrink on the way).

        Plain floats: 4 axes are cheaper in Python than through numpy's per-call overhead (this
        runs every cycle of a ramp)."""
        m = self.m
        tf = self._flat_f
        n = self.n
        k1 = min(k + 1, n - 1)
        k2 = min(k + 2, n - 1)
        k0 = max(k - 1, 0)
        q2 = tf[k2 * m:k2 * m + m].tolist()
        q1 = tf[k1 * m:k1 * m + m].tolist()
        q = tf[k * m:k * m + m].tolist()
        q0 = tf[k0 * m:k0 * m + m].tolist()
        rr = self.r * self.r
        jl = self._j_list
        own_j = self._own_j
        own = 0.0 if own_j is None else r_hi ** 3 * float(own_j[k])
        best_rho = math.inf
        best_sigma = math.inf
        for i, a in enumerate(self._a_list):
            x = q[i]
            d = q1[i] - x
            ad = abs(d)
            if ad > 1e-12:
                dd = q1[i] - 2.0 * x + q0[i]
                dd1 = q2[i] - 2.0 * q1[i] + x  # the next sample's: the curve uses both
                sd = direction * (1.0 if d > 0.0 else -1.0)
                aligned = sd * dd if sd * dd > sd * dd1 else sd * dd1
                if aligned < 0.0:
                    aligned = 0.0
                if abs(dd1) > abs(dd):
                    dd = dd1
                budget = a - rr * aligned
                floor = MIN_BUDGET * a if direction < 0.0 else 0.0  # a stop always progresses
                if budget < floor:
                    budget = floor
                step = budget / ad
                if jl is not None:
                    j = jl[i]
                    half = 0.5 * j * (1.0 - own)
                    if half < MIN_BUDGET * j:
                        half = MIN_BUDGET * j
                    add = abs(dd)
                    if add > 1e-12 and r_hi > 0.0:
                        cross_cap = half / (3.0 * r_hi * add)
                        if cross_cap < step:
                            step = cross_cap
                    sig = half / ad
                    if sig < best_sigma:
                        best_sigma = sig
                if step < best_rho:
                    best_rho = step
        return min(1.0, best_rho), best_sigma

    def _ramp(self, k: int) -> None:
        """One cycle of the rate towards :attr:`target` (see the module docstring).

        With a jerk limit the slope changes by at most σ a cycle, so a goal that comes too close
        for the slope to be taken back in time (a goal lowered while speeding up) is passed and
        come back to, never reached by a jump of the slope; the rate never goes below 0, nor
        above the envelope where it is above 1."""
        g = self.target
        r = self.r
        rho = self.rho
        env = self._envelope
        if env is not None and self.goal > 1.0 and rho > 0.0 and self._j_list is not None:
            # speeding up above 1 towards an envelope that falls ahead: aim at where it will be
            # once the slope is taken back (the envelope falls at most its design slope a sample)
            _, sig = self._budgets(k, 1.0, max(r, 1.0))
            ahead = int(self.u + r * (rho / sig + 2.0))
            g = min(g, float(env[min(ahead, self.n - 1)]))
        e = g - r
        if e == 0.0 and rho == 0.0:
            return
        direction = 1.0 if e > 0.0 or (e == 0.0 and rho < 0.0) else -1.0
        rho_max, sigma = self._budgets(k, direction, r)
        if sigma == math.inf:  # acceleration-limited only: the slope jumps to its budget
            rho = direction * min(rho_max, abs(e))
            r_new = r + rho
        else:
            # the budgets shrink as the rate grows: the way to a higher goal is braked for with
            # the σ it will have there
            # (and with BRAKE_MARGIN of it: σ also changes along the path, with its step)
            sigma_brake = BRAKE_MARGIN * (
                sigma if direction < 0.0 else min(sigma, self._budgets(k, direction, g)[1]))
            s_prev = rho * direction  # the slope's component towards the goal (< 0: away)
            left = abs(e)
            if left <= sigma and abs(s_prev - left) <= sigma:
                s = left  # arrives this cycle, the slope then back to 0 within σ
            else:
                s_brake = (-3.0 * sigma_brake
                           + math.sqrt(9.0 * sigma_brake ** 2 + 8.0 * sigma_brake * left)) / 2.0
                s = min(max(s_brake, s_prev - sigma), s_prev + sigma)
                if s > rho_max:  # the acceleration limit: the slope comes down to it at σ
                    s = max(rho_max, s_prev - sigma)
            rho = direction * s
            r_new = r + rho
        if r_new < 0.0:  # never backwards along the path
            r_new = 0.0
            rho = -r
        elif r_new > 1.0:
            cap = self.cap()
            if r_new > cap:  # never above the velocity the path allows there
                r_new = max(cap, min(r, r_new))
                rho = r_new - r
        if abs(g - r_new) < 1e-12 and abs(rho) <= sigma:
            r_new = g
        self.r = r_new
        self.rho = 0.0 if r_new == g else rho

    def next(self) -> list[int]:
        """Targets for this cycle (Python ints), then advance ``u`` by the updated rate."""
        n = self.n
        m = self.m
        u = self.u
        k = int(u)
        if k >= n - 1:
            self.u = float(n - 1)
            self.emitted_end = True
            out = self._flat[(n - 1) * m:n * m].tolist()
        else:
            f = u - k
            if f == 0.0:
                out = self._flat[k * m:k * m + m].tolist()
            else:
                out = [int(math.floor(x + 0.5)) for x in self._hermite(k, f)]
        if self.r != self.target or self.rho != 0.0:
            self._ramp(min(k, n - 1))
        self.u = min(u + self.r, float(n - 1))
        return out

    def position(self, u: float) -> list[float]:
        """The path at fractional index ``u`` (unrounded counts; the samples at integral u)."""
        k = min(int(u), self.n - 1)
        if k >= self.n - 1:
            return [float(x) for x in self._flat_f[(self.n - 1) * self.m:self.n * self.m].tolist()]
        return self._hermite(k, u - k)

    def _hermite(self, k: int, f: float) -> list[float]:
        """Catmull–Rom between samples k and k+1 at fraction f ∈ [0, 1)."""
        m = self.m
        n = self.n
        tf = self._flat_f
        k0 = max(k - 1, 0)
        k2 = min(k + 2, n - 1)
        p0 = tf[k0 * m:k0 * m + m].tolist()
        p1 = tf[k * m:k * m + m].tolist()
        p2 = tf[(k + 1) * m:(k + 1) * m + m].tolist()
        p3 = tf[k2 * m:k2 * m + m].tolist()
        # tangents by central differences, one-sided at the ends
        s0 = 0.5 if k > 0 else 1.0
        s1 = 0.5 if k + 2 < n else 1.0
        f2 = f * f
        f3 = f2 * f
        h00 = 2.0 * f3 - 3.0 * f2 + 1.0
        h10 = f3 - 2.0 * f2 + f
        h01 = -2.0 * f3 + 3.0 * f2
        h11 = f3 - f2
        out = []
        for a, b, c, d in zip(p0, p1, p2, p3):
            m0 = (c - (a if k > 0 else b)) * s0
            m1 = ((d if k + 2 < n else c) - b) * s1
            out.append(h00 * b + h10 * m0 + h01 * c + h11 * m1)
        return out
