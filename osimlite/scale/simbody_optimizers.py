"""Simbody's two optimizers for an Assembler without constraint equations, in NumPy: ``LBFGSOptimizer``
(``SimTKmath/Optimizers/src/lbfgs.cpp``: Nocedal's L-BFGS with the Moré–Thuente line search
``mcsrch``/``mcstep``) and ``LBFGSBOptimizer`` (``lbfgsb.cpp``: Byrd, Lu, Nocedal and Zhu's L-BFGS-B 2.1
with MINPACK-2's ``dcsrch``/``dcstep``), each with Simbody's scaled convergence test
max_i |gᵢ|·max(1, |xᵢ|) / max(0.1, |f|) ≤ tolerance (``lbfgs_``; ``projgr_`` with the projected gradient).

:func:`lbfgs` follows ``lbfgs_`` statement by statement. :func:`lbfgsb` follows ``mainlb_``'s control flow,
tests and line search statement by statement; its generalized Cauchy point and subspace minimisation use the
limited-memory matrix B as a dense n×n matrix (built by the BFGS recursion from θI over the stored pairs, which
equals the compact representation of ``cauchy_``/``formk_``/``subsm_``): the same quantities up to round-off,
for the small n of a model's coordinates.
"""
from __future__ import annotations

import math

import numpy as np

#: SimTK::SignificantReal for double, Eps^(7/8): LBFGSOptimizer's default xtol
SIGNIFICANT_REAL = float(np.finfo(float).eps) ** 0.875
#: float(0.66f): mcstep_ writes ``.66f``, a single-precision literal promoted to double
_F066 = float(np.float32(0.66))
_FTOL, _GTOL, _STPMIN, _STPMAX, _XTRAPF, _MAXFEV = 1e-4, 0.9, 1e-20, 1e20, 4.0, 20
HISTORY = 50


def _converged(f: float, x: np.ndarray, g: np.ndarray, eps: float) -> bool:
    """lbfgs_'s test: the scaled infinity norm max |gᵢ|·max(1,|xᵢ|)/max(0.1,|f|) ≤ eps."""
    fscale = 1.0 / max(0.1, abs(f))
    return float(np.max(np.abs(g) * fscale * np.maximum(1.0, np.abs(x)))) <= eps


class LineSearchFailed(Exception):
    """mcsrch_ ended with info ≠ 1 (Simbody throws OptimizerFailed)."""

    def __init__(self, info: int):
        super().__init__(info)
        self.info = info


_INFO = {0: "improper input parameters", 2: "relative width of the interval of uncertainty is at most xtol",
         3: "more than 20 function evaluations were required at the present iteration",
         4: "the step is too small", 5: "the step is too large",
         6: "rounding errors prevent further progress", 7: "error in input parameters to mcsrch",
         8: "the search direction is not a descent direction", 9: "error in input parameters to mcstep"}


def _mcstep(stx, fx, dx, sty, fy, dy, stp, fp, dp, brackt, stpmin, stpmax):
    """Moré–Thuente's safeguarded step (lbfgs.cpp ``mcstep_``). Returns
    (stx, fx, dx, sty, fy, dy, stp, brackt, info)."""
    if ((brackt and (stp <= min(stx, sty) or stp >= max(stx, sty))) or dx * (stp - stx) >= 0.0
            or stpmax < stpmin):
        return stx, fx, dx, sty, fy, dy, stp, brackt, 9
    sgnd = dp * (dx / abs(dx))
    if fp > fx:
        info, bound = 1, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp < stx:
            gamma = -gamma
        p = gamma - dx + theta
        q = gamma - dx + gamma + dp
        r = p / q
        stpc = stx + r * (stp - stx)
        stpq = stx + dx / ((fx - fp) / (stp - stx) + dx) / 2 * (stp - stx)
        stpf = stpc if abs(stpc - stx) < abs(stpq - stx) else stpc + (stpq - stpc) / 2
        brackt = True
    elif sgnd < 0.0:
        info, bound = 2, False
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma - dp + gamma + dx
        r = p / q
        stpc = stp + r * (stx - stp)
        stpq = stp + dp / (dp - dx) * (stx - stp)
        stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
        brackt = True
    elif abs(dp) < abs(dx):
        info, bound = 3, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(max(0.0, t * t - dx / s * (dp / s)))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma + (dx - dp) + gamma
        r = p / q
        if r < 0.0 and gamma != 0.0:
            stpc = stp + r * (stx - stp)
        elif stp > stx:
            stpc = stpmax
        else:
            stpc = stpmin
        stpq = stp + dp / (dp - dx) * (stx - stp)
        if brackt:
            stpf = stpc if abs(stp - stpc) < abs(stp - stpq) else stpq
        else:
            stpf = stpc if abs(stp - stpc) > abs(stp - stpq) else stpq
    else:
        info, bound = 4, False
        if brackt:
            theta = (fp - fy) * 3 / (sty - stp) + dy + dp
            s = max(abs(theta), abs(dy), abs(dp))
            t = theta / s
            gamma = s * math.sqrt(t * t - dy / s * (dp / s))
            if stp > sty:
                gamma = -gamma
            p = gamma - dp + theta
            q = gamma - dp + gamma + dy
            r = p / q
            stpc = stp + r * (sty - stp)
            stpf = stpc
        elif stp > stx:
            stpf = stpmax
        else:
            stpf = stpmin
    if fp > fx:
        sty, fy, dy = stp, fp, dp
    else:
        if sgnd < 0.0:
            sty, fy, dy = stx, fx, dx
        stx, fx, dx = stp, fp, dp
    stpf = max(stpmin, min(stpmax, stpf))
    stp = stpf
    if brackt and bound:
        d = stx + (sty - stx) * _F066
        stp = min(d, stp) if sty > stx else max(d, stp)
    return stx, fx, dx, sty, fy, dy, stp, brackt, info


def _mcsrch(fun, x, f, g, s, stp, xtol):
    """The line search (lbfgs.cpp ``mcsrch_``) from x (f, g) along s with first trial step stp.

    Returns (x, f, g, stp, nfev) at the accepted point (info 1); raises
    :class:`LineSearchFailed` with (x, f, g) of the last trial point attached otherwise."""
    ftol, gtol = _FTOL, _GTOL
    if stp <= 0.0 or ftol < 0.0 or xtol < 0.0 or _MAXFEV <= 0:
        raise LineSearchFailed(7)
    dginit = float(g @ s)
    if dginit >= 0.0:
        raise LineSearchFailed(8)
    infoc = 1
    brackt = False
    stage1 = True
    nfev = 0
    finit = f
    dgtest = ftol * dginit
    width = _STPMAX - _STPMIN
    width1 = 2 * width
    wa = x.copy()
    stx, fx, dgx = 0.0, finit, dginit
    sty, fy, dgy = 0.0, finit, dginit
    while True:
        if brackt:
            stmin, stmax = min(stx, sty), max(stx, sty)
        else:
            stmin = stx
            stmax = stp + _XTRAPF * (stp - stx)
        stp = max(stp, _STPMIN)
        stp = min(stp, _STPMAX)
        if ((brackt and (stp <= stmin or stp >= stmax)) or nfev >= _MAXFEV - 1 or infoc == 0
                or (brackt and stmax - stmin <= xtol * stmax)):
            stp = stx
        x = wa + stp * s
        f, g = fun(x)
        info = 0
        nfev += 1
        dg = float(g @ s)
        ftest1 = finit + stp * dgtest
        if (brackt and (stp <= stmin or stp >= stmax)) or infoc == 0:
            info = 6
        if stp == _STPMAX and f <= ftest1 and dg <= dgtest:
            info = 5
        if stp == _STPMIN and (f > ftest1 or dg >= dgtest):
            info = 4
        if nfev >= _MAXFEV:
            info = 3
        if brackt and stmax - stmin <= xtol * stmax:
            info = 2
        if f <= ftest1 and abs(dg) <= gtol * (-dginit):
            info = 1
        if info != 0:
            if info == 1:
                return x, f, g, stp, nfev
            err = LineSearchFailed(info)
            err.point = (x, f, g, nfev)
            raise err
        if stage1 and f <= ftest1 and dg >= min(ftol, gtol) * dginit:
            stage1 = False
        if stage1 and f <= fx and f > ftest1:
            fm = f - stp * dgtest
            fxm = fx - stx * dgtest
            fym = fy - sty * dgtest
            dgm = dg - dgtest
            dgxm = dgx - dgtest
            dgym = dgy - dgtest
            stx, fxm, dgxm, sty, fym, dgym, stp, brackt, infoc = _mcstep(
                stx, fxm, dgxm, sty, fym, dgym, stp, fm, dgm, brackt, stmin, stmax)
            fx = fxm + stx * dgtest
            fy = fym + sty * dgtest
            dgx = dgxm + dgtest
            dgy = dgym + dgtest
        else:
            stx, fx, dgx, sty, fy, dgy, stp, brackt, infoc = _mcstep(
                stx, fx, dgx, sty, fy, dgy, stp, f, dg, brackt, stmin, stmax)
        if brackt:
            if abs(sty - stx) >= 0.66 * width1:
                stp = stx + (sty - stx) / 2
            width1 = width
            width = abs(sty - stx)


def lbfgs(fun, x0: np.ndarray, eps: float, m: int = HISTORY, xtol: float = SIGNIFICANT_REAL,
          max_iterations: int = 20000):
    """Simbody's ``LBFGSOptimizer::lbfgs_`` minimising ``fun`` (x -> (f, g)) from x0.

    Returns (x, f, iterations, status). ``max_iterations`` is a safety net only (Simbody's L-BFGS
    has no iteration limit); reaching it gives status ``iteration limit``."""
    x = np.array(x0, float)
    f, g = fun(x)
    if _converged(f, x, g, eps):
        return x, f, 0, "converged at start"
    n = x.size
    gnorm = math.sqrt(float(g @ g))
    stp1 = 1.0 / gnorm
    S = np.zeros((m, n))         # search steps, circular, slot ``point``
    Y = np.zeros((m, n))         # gradient differences
    rho = np.zeros(m)
    alpha = np.zeros(m)
    S[0] = -g
    point = 0
    it = 0
    while True:
        it += 1
        if it > max_iterations:
            return x, f, it - 1, "iteration limit"
        if it != 1:
            bound = min(it - 1, m)
            npt = (point - 1) % m                # the latest pair
            ys = float(Y[npt] @ S[npt])
            yy = float(Y[npt] @ Y[npt])
            diag = ys / yy
            rho[npt] = 1.0 / ys
            w = -g
            cp = point
            for _ in range(bound):
                cp = (cp - 1) % m
                sq = float(S[cp] @ w)
                alpha[cp] = rho[cp] * sq
                w = w - alpha[cp] * Y[cp]
            w = w * diag
            for _ in range(bound):
                yr = float(Y[cp] @ w)
                beta = alpha[cp] - rho[cp] * yr
                w = w + beta * S[cp]
                cp = (cp + 1) % m
            S[point] = w
        stp = stp1 if it == 1 else 1.0
        gold = g
        try:
            x, f, g, stp, _ = _mcsrch(fun, x, f, g, S[point], stp, xtol)
        except LineSearchFailed as e:
            if hasattr(e, "point"):
                x, f, g, _ = e.point
            return x, f, it, f"line search: {_INFO.get(e.info, e.info)} (info {e.info})"
        S[point] = S[point] * stp
        Y[point] = g - gold
        point = (point + 1) % m
        if _converged(f, x, g, eps):
            return x, f, it, "converged"




# ====================================================================== L-BFGS-B 2.1 (lbfgsb.cpp)
_B_FTOL, _B_GTOL, _B_XTOL = 1e-3, 0.9, 0.1      # lnsrlb_'s constants for dcsrch_
EPSMCH = float(np.finfo(float).eps)             # dpmeps_() on IEEE doubles with round-to-nearest


def _dcstep(stx, fx, dx, sty, fy, dy, stp, fp, dp, brackt, stpmin, stpmax):
    """MINPACK-2's safeguarded step (lbfgsb.cpp ``dcstep_``): (stx, fx, dx, sty, fy, dy, stp, brackt)."""
    sgnd = dp * (dx / abs(dx))
    if fp > fx:
        theta = (fx - fp) * 3.0 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp < stx:
            gamma = -gamma
        p = gamma - dx + theta
        q = gamma - dx + gamma + dp
        r = p / q
        stpc = stx + r * (stp - stx)
        stpq = stx + dx / ((fx - fp) / (stp - stx) + dx) / 2.0 * (stp - stx)
        stpf = stpc if abs(stpc - stx) < abs(stpq - stx) else stpc + (stpq - stpc) / 2
        brackt = True
    elif sgnd < 0.0:
        theta = (fx - fp) * 3.0 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(t * t - dx / s * (dp / s))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma - dp + gamma + dx
        r = p / q
        stpc = stp + r * (stx - stp)
        stpq = stp + dp / (dp - dx) * (stx - stp)
        stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
        brackt = True
    elif abs(dp) < abs(dx):
        theta = (fx - fp) * 3.0 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        t = theta / s
        gamma = s * math.sqrt(max(0.0, t * t - dx / s * (dp / s)))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma + (dx - dp) + gamma
        r = p / q
        if r < 0.0 and gamma != 0.0:
            stpc = stp + r * (stx - stp)
        elif stp > stx:
            stpc = stpmax
        else:
            stpc = stpmin
        stpq = stp + dp / (dp - dx) * (stx - stp)
        if brackt:
            stpf = stpc if abs(stpc - stp) < abs(stpq - stp) else stpq
            d = stp + (sty - stp) * 0.66
            stpf = min(d, stpf) if stp > stx else max(d, stpf)
        else:
            stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
            stpf = max(stpmin, min(stpmax, stpf))
    else:
        if brackt:
            theta = (fp - fy) * 3.0 / (sty - stp) + dy + dp
            s = max(abs(theta), abs(dy), abs(dp))
            t = theta / s
            gamma = s * math.sqrt(t * t - dy / s * (dp / s))
            if stp > sty:
                gamma = -gamma
            p = gamma - dp + theta
            q = gamma - dp + gamma + dy
            r = p / q
            stpf = stp + r * (sty - stp)
        elif stp > stx:
            stpf = stpmax
        else:
            stpf = stpmin
    if fp > fx:
        sty, fy, dy = stp, fp, dp
    else:
        if sgnd < 0.0:
            sty, fy, dy = stx, fx, dx
        stx, fx, dx = stp, fp, dp
    return stx, fx, dx, sty, fy, dy, stpf, brackt


class _Dcsrch:
    """MINPACK-2's line search (lbfgsb.cpp ``dcsrch_``) as a reverse-communication object:
    :meth:`start` then :meth:`step` with each new (f, g·d); both return (task, stp)."""

    def __init__(self, ftol, gtol, xtol, stpmin, stpmax):
        self.ftol, self.gtol, self.xtol, self.stpmin, self.stpmax = ftol, gtol, xtol, stpmin, stpmax

    def start(self, f, g, stp):
        if stp < self.stpmin:
            return "ERROR: STP .LT. STPMIN", stp
        if stp > self.stpmax:
            return "ERROR: STP .GT. STPMAX", stp
        if g >= 0.0:
            return "ERROR: INITIAL G .GE. ZERO", stp
        self.brackt, self.stage = False, 1
        self.finit, self.ginit = f, g
        self.gtest = self.ftol * g
        self.width = self.stpmax - self.stpmin
        self.width1 = 2 * self.width
        self.stx, self.fx, self.gx = 0.0, f, g
        self.sty, self.fy, self.gy = 0.0, f, g
        self.stmin, self.stmax = 0.0, stp + stp * 4
        return "FG", stp

    def step(self, f, g, stp):
        ftest = self.finit + stp * self.gtest
        if self.stage == 1 and f <= ftest and g >= 0.0:
            self.stage = 2
        task = ""
        if self.brackt and (stp <= self.stmin or stp >= self.stmax):
            task = "WARNING: ROUNDING ERRORS PREVENT PROGRESS"
        if self.brackt and self.stmax - self.stmin <= self.xtol * self.stmax:
            task = "WARNING: XTOL TEST SATISFIED"
        if stp == self.stpmax and f <= ftest and g <= self.gtest:
            task = "WARNING: STP = STPMAX"
        if stp == self.stpmin and (f > ftest or g >= self.gtest):
            task = "WARNING: STP = STPMIN"
        if f <= ftest and abs(g) <= self.gtol * (-self.ginit):
            task = "CONVERGENCE"
        if task:
            return task, stp
        gt = self.gtest
        if self.stage == 1 and f <= self.fx and f > ftest:
            fm, fxm, fym = f - stp * gt, self.fx - self.stx * gt, self.fy - self.sty * gt
            gm, gxm, gym = g - gt, self.gx - gt, self.gy - gt
            self.stx, fxm, gxm, self.sty, fym, gym, stp, self.brackt = _dcstep(
                self.stx, fxm, gxm, self.sty, fym, gym, stp, fm, gm, self.brackt, self.stmin, self.stmax)
            self.fx, self.fy = fxm + self.stx * gt, fym + self.sty * gt
            self.gx, self.gy = gxm + gt, gym + gt
        else:
            self.stx, self.fx, self.gx, self.sty, self.fy, self.gy, stp, self.brackt = _dcstep(
                self.stx, self.fx, self.gx, self.sty, self.fy, self.gy, stp, f, g, self.brackt,
                self.stmin, self.stmax)
        if self.brackt:
            if abs(self.sty - self.stx) >= self.width1 * 0.66:
                stp = self.stx + (self.sty - self.stx) / 2
            self.width1 = self.width
            self.width = abs(self.sty - self.stx)
        if self.brackt:
            self.stmin, self.stmax = min(self.stx, self.sty), max(self.stx, self.sty)
        else:
            self.stmin = stp + (stp - self.stx) * 1.1
            self.stmax = stp + (stp - self.stx) * 4
        stp = max(stp, self.stpmin)
        stp = min(stp, self.stpmax)
        if (self.brackt and (stp <= self.stmin or stp >= self.stmax)) or (
                self.brackt and self.stmax - self.stmin <= self.xtol * self.stmax):
            stp = self.stx
        return "FG", stp


def _projgr(x, f, g, lower, upper, nbd) -> float:
    """Simbody's ``projgr_``: the infinity norm of the projected gradient scaled by
    max(1, |xᵢ|) / max(0.1, |f|)."""
    gi = g.copy()
    neg, pos = gi < 0, ~(gi < 0)
    up = neg & (nbd >= 2) & (nbd != 0)
    gi[up] = np.maximum(x[up] - upper[up], gi[up])
    lo = pos & (nbd <= 2) & (nbd != 0)
    gi[lo] = np.minimum(x[lo] - lower[lo], gi[lo])
    fscale = 1.0 / max(0.1, abs(f))
    return float(np.max(np.abs(gi) * fscale * np.maximum(1.0, np.abs(x))))


def _bfgs_matrix(S: list, Y: list, theta: float, n: int) -> np.ndarray:
    """The L-BFGS-B matrix B (n×n): θI updated by BFGS with the stored pairs, oldest first (equal
    to the compact representation θI − W M Wᵀ the Fortran code applies)."""
    B = theta * np.eye(n)
    for s, y in zip(S, Y):
        Bs = B @ s
        B += np.outer(y, y) / (y @ s) - np.outer(Bs, Bs) / (s @ Bs)
    return B


def _cauchy(x, g, lower, upper, nbd, iwhere, B, theta, sbgnrm):
    """The generalized Cauchy point (``cauchy_``) along the projected steepest descent path of the
    quadratic model with matrix B; returns xcp (iwhere updated in place)."""
    n = x.size
    if sbgnrm <= 0.0:
        return x.copy()
    bnded = True
    nfree = n + 1
    brk = []                      # (t, i) breakpoints, in variable order
    d = np.zeros(n)
    f1 = 0.0
    for i in range(n):
        neggi = -g[i]
        if iwhere[i] != 3 and iwhere[i] != -1:
            tl = x[i] - lower[i] if nbd[i] <= 2 else 0.0
            tu = upper[i] - x[i] if nbd[i] >= 2 else 0.0
            xlower = nbd[i] <= 2 and tl <= 0.0
            xupper = nbd[i] >= 2 and tu <= 0.0
            iwhere[i] = 0
            if xlower:
                if neggi <= 0.0:
                    iwhere[i] = 1
            elif xupper:
                if neggi >= 0.0:
                    iwhere[i] = 2
            elif abs(neggi) <= 0.0:
                iwhere[i] = -3
        else:
            tl = tu = 0.0
        if iwhere[i] != 0 and iwhere[i] != -1:
            d[i] = 0.0
        else:
            d[i] = neggi
            f1 -= neggi * neggi
            if nbd[i] <= 2 and nbd[i] != 0 and neggi < 0.0:
                brk.append((tl / (-neggi), i))
            elif nbd[i] >= 2 and neggi > 0.0:
                brk.append((tu / neggi, i))
            else:
                nfree -= 1
                if abs(neggi) > 0.0:
                    bnded = False
    xcp = x.copy()
    if not brk and nfree == n + 1:
        return xcp
    f2 = float(d @ B @ d)
    f2_org = -theta * f1
    dtm = -f1 / f2
    tsum = 0.0
    if brk:
        order = sorted(range(len(brk)), key=lambda k: brk[k][0])
        nleft = len(brk)
        tj = 0.0
        for k in order:
            tj0 = tj
            tj, ibp = brk[k]
            nleft -= 1
            dt = tj - tj0
            if dtm < dt:
                break
            tsum += dt
            dibp = d[ibp]
            d[ibp] = 0.0
            if dibp > 0.0:
                xcp[ibp] = upper[ibp]
                iwhere[ibp] = 2
            else:
                xcp[ibp] = lower[ibp]
                iwhere[ibp] = 1
            if nleft == 0 and len(brk) == n:
                return xcp
            zc = np.where(d != 0.0, tsum * d, xcp - x)   # the breakpoint, relative to x
            f1 = float(g @ d + zc @ B @ d)
            f2 = max(EPSMCH * f2_org, float(d @ B @ d))
            if nleft > 0:
                dtm = -f1 / f2
            elif bnded:
                dtm = 0.0
            else:
                dtm = -f1 / f2
    dtm = max(dtm, 0.0)
    tsum += dtm
    return xcp + tsum * d


def lbfgsb(fun, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, pgtol: float, m: int = HISTORY,
           factr: float = 1e7, max_iterations: int = 20000):
    """Simbody's ``LBFGSBOptimizer`` minimising ``fun`` (x -> (f, g)) over lower ≤ x ≤ upper
    (±inf: unbounded) from x0, stopping on Simbody's scaled projected gradient ≤ ``pgtol`` or on a
    relative reduction of f ≤ ``factr``·ε. Returns (x, f, iterations, status); a status other
    than ``converged…`` is an abnormal end where Simbody throws (x: its last point)."""
    x = np.array(x0, float)
    n = x.size
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    nbd = np.where(np.isfinite(lower), np.where(np.isfinite(upper), 2, 1), np.where(np.isfinite(upper), 3, 0))
    # active_: project x0, classify the variables
    x = np.where((nbd > 0) & (nbd <= 2) & (x < lower), lower, x)
    x = np.where((nbd >= 2) & (x > upper), upper, x)
    iwhere = np.where(nbd == 0, -1, np.where((nbd == 2) & (upper - lower <= 0.0), 3, 0))
    cnstnd = bool(np.any(nbd != 0))
    boxed = bool(np.all(nbd == 2))
    tol = factr * EPSMCH
    f, g = fun(x)
    sbgnrm = _projgr(x, f, g, lower, upper, nbd)
    if sbgnrm <= pgtol:
        return x, f, 0, "converged at start"
    S, Y = [], []
    theta = 1.0
    it = 0
    while True:
        if it >= max_iterations:
            return x, f, it, "iteration limit"
        col = len(S)
        # ------------------------------------------------ generalized Cauchy point and subspace step
        B = _bfgs_matrix(S, Y, theta, n) if col else theta * np.eye(n)
        if not cnstnd and col > 0:
            z = x.copy()
            free = np.arange(n)
        else:
            z = _cauchy(x, g, lower, upper, nbd, iwhere, B, theta, sbgnrm)
            free = np.flatnonzero(iwhere <= 0)
        if free.size and col:
            Bff = B[np.ix_(free, free)]
            try:
                L = np.linalg.cholesky(Bff)
            except np.linalg.LinAlgError:        # formk_ failed: refresh the memory and restart
                S, Y, theta = [], [], 1.0
                continue
            r = -(g + B @ (z - x))[free]
            du = np.linalg.solve(L.T, np.linalg.solve(L, r))
            alpha, temp1, ibd = 1.0, 1.0, -1
            for j, k in enumerate(free):
                dk = du[j]
                if nbd[k] != 0:
                    if dk < 0.0 and nbd[k] <= 2:
                        temp2 = lower[k] - z[k]
                        if temp2 >= 0.0:
                            temp1 = 0.0
                        elif dk * alpha < temp2:
                            temp1 = temp2 / dk
                    elif dk > 0.0 and nbd[k] >= 2:
                        temp2 = upper[k] - z[k]
                        if temp2 <= 0.0:
                            temp1 = 0.0
                        elif dk * alpha > temp2:
                            temp1 = temp2 / dk
                    if temp1 < alpha:
                        alpha, ibd = temp1, j
            if alpha < 1.0:
                k = free[ibd]
                if du[ibd] > 0.0:
                    z[k], du[ibd] = upper[k], 0.0
                elif du[ibd] < 0.0:
                    z[k], du[ibd] = lower[k], 0.0
            z[free] = z[free] + alpha * du
        d = z - x
        # ------------------------------------------------ line search (lnsrlb_)
        dtd = float(d @ d)
        dnorm = math.sqrt(dtd)
        stpmx = 1e10
        if cnstnd:
            if it == 0:
                stpmx = 1.0
            else:
                for i in range(n):
                    a1 = d[i]
                    if nbd[i] != 0:
                        if a1 < 0.0 and nbd[i] <= 2:
                            a2 = lower[i] - x[i]
                            if a2 >= 0.0:
                                stpmx = 0.0
                            elif a1 * stpmx < a2:
                                stpmx = a2 / a1
                        elif a1 > 0.0 and nbd[i] >= 2:
                            a2 = upper[i] - x[i]
                            if a2 <= 0.0:
                                stpmx = 0.0
                            elif a1 * stpmx > a2:
                                stpmx = a2 / a1
        stp = min(1.0 / dnorm, stpmx) if it == 0 and not boxed else 1.0
        t, r, fold = x.copy(), g.copy(), f
        gd = float(g @ d)
        gdold = gd
        ls = _Dcsrch(_B_FTOL, _B_GTOL, _B_XTOL, 0.0, stpmx)
        failed = gd >= 0.0                         # info = -4: not a descent direction
        ifun = 0
        if not failed:
            task, stp = ls.start(f, gd, stp)
            failed = task.startswith("ERROR")
            while not failed and task == "FG":
                ifun += 1
                if ifun - 1 >= 20:                 # iback >= 20
                    failed = True
                    break
                x = z.copy() if stp == 1.0 else stp * d + t
                f, g = fun(x)
                gd = float(g @ d)
                task, stp = ls.step(f, gd, stp)
                failed = task.startswith("ERROR")
        if failed:
            x, g, f = t, r, fold
            if not S:
                return x, f, it + 1, "abnormal termination in line search"
            S, Y, theta = [], [], 1.0              # RESTART_FROM_LNSRCH
            continue
        it += 1
        sbgnrm = _projgr(x, f, g, lower, upper, nbd)
        if sbgnrm <= pgtol:
            return x, f, it, "converged"
        if fold - f <= tol * max(abs(fold), abs(f), 1.0):
            return x, f, it, "converged (relative reduction of f)"
        yv = g - r
        rr = float(yv @ yv)
        if stp == 1.0:
            dr, ddum = gd - gdold, -gdold
        else:
            dr, ddum = (gd - gdold) * stp, -gdold * stp
            d = d * stp
        if dr <= EPSMCH * ddum:
            continue                               # the BFGS update is skipped
        if len(S) == m:
            S.pop(0)
            Y.pop(0)
        S.append(d.copy())
        Y.append(yv)
        theta = rr / dr
        # formt_: T = θ SᵀS + L D⁻¹ Lᵀ must be positive definite, else the memory is refreshed
        Sm, Ym = np.array(S), np.array(Y)
        SY = Sm @ Ym.T
        Lm = np.tril(SY, -1)
        T = theta * (Sm @ Sm.T) + Lm @ np.diag(1.0 / np.diag(SY)) @ Lm.T
        try:
            np.linalg.cholesky(T)
        except np.linalg.LinAlgError:
            S, Y, theta = [], [], 1.0
