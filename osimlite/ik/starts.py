"""Where the batched IK solver starts, and how it checks its basins (issue 10, issue 24).

A mixin of :class:`osimlite.ik.solver.BatchSolver`: the start poses of a run's first frame
(the default pose and bounds-respecting perturbations), their batched solve and choice
(``_global_start``, ``_pick_start``), their recombination subtree by subtree (``_recombine``),
the probe of each run's last coarse frame (``_probe_rows``, ``_settle_probes``) and the
neighbour check (``_check_neighbours``). See ``docs/ik.md``, *Basins*.
"""
from __future__ import annotations

import numpy as np


def _lower(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a < b by more than 1e-9·(1 + |b|), or a finite where b is +inf (an infeasible point)."""
    with np.errstate(invalid="ignore"):
        return (a < b - 1e-9 * (1 + np.abs(b))) | (np.isfinite(a) & ~np.isfinite(b))


class StartsMixin:
    """First-frame starts, probes and the neighbour check; uses the solver's ``problem``,
    ``options``, ``_lm``, ``objective``, ``_positions``, ``_objective_pairs`` and caches."""

    def _probe_rows(self, coarse_l: list):
        """(probe frames, their start rows Z, the rows' frames): the last coarse frame of every
        run with at least two frames, from each of :meth:`start_poses` (``probe_starts``)."""
        frames = np.array([c[-1] for c in coarse_l if c.size >= 1], dtype=int)
        if frames.size == 0:
            return None
        starts = self.start_poses(self.options.probe_starts)
        k = len(starts)
        return frames, np.tile(starts, (len(frames), 1)), np.repeat(frames, k)

    def _settle_probes(self, Z: np.ndarray, probe, z_probe: np.ndarray, runs: list, coarse_l: list,
                       seeds: np.ndarray, coarse: np.ndarray) -> None:
        """Compare each probe (its best start, possibly not converged: its J is an upper bound) with the
        run's own solution of that frame. A probe lower by more than ``basin_tol`` (relative)
        means the run inherited a wrong basin from its first frame: the run's coarse frames (and
        its first frame) are solved again from the probe's pose, every frame keeping the lower J,
        and the frames whose J fell by more than ``basin_tol`` are recorded in ``self.basins``."""
        frames, _, rows = probe
        k = len(rows) // len(frames)
        J = self.objective(z_probe, rows).reshape(len(frames), k)
        Zs = z_probe.reshape(len(frames), k, -1)
        zbest = Zs[np.arange(len(frames)), J.argmin(axis=1)]
        Jp = J.min(axis=1)
        Jown = self.objective(Z[frames], frames)
        tol = self.options.basin_tol
        wrong = np.flatnonzero(Jp < Jown * (1 - tol) - 1e-12)
        if wrong.size == 0:
            return
        for i in wrong:
            f = int(frames[i])
            run = next(r for r in runs if f in r)
            idx = np.unique(np.concatenate([[run[0], f], coarse[seeds == run[0]]]))   # its first and coarse frames
            before = Z[idx].copy()
            Jb = self.objective(before, idx)
            cand = self._lm(np.repeat(zbest[i][None], len(idx), axis=0), idx)
            Jc = self.objective(cand, idx)
            take = _lower(Jc, Jb)
            Z[idx[take]] = cand[take]
            fell = take & (Jc < Jb * (1 - tol))
            if fell.any():
                at = int(np.flatnonzero(idx == f)[0]) if fell[idx == f].any() else int(np.flatnonzero(fell)[0])
                self.basins.append({"run": (int(run[0]), int(run[-1])), "frames": idx[fell].tolist(),
                                    "probe": int(idx[at]), "J_before": float(Jb[at]), "J_after": float(Jc[at]),
                                    "z_before": before[at].copy(), "z_after": cand[at].copy()})

    def start_poses(self, n_perturbed: int | None = None) -> np.ndarray:
        """(1 + n, nz) starts for a first frame: the default pose (OpenSim's start) and ``n``
        perturbations of it that respect the bounds. Rotational coordinates move by
        ±``perturbation`` rad in sign patterns of a Hadamard matrix (every pair of coordinates
        sees all four sign combinations across the starts); clamped ones stay inside their
        range and move off a bound their default sits on; translations are left to the data."""
        pr = self.problem
        n = self.options.starts if n_perturbed is None else n_perturbed
        if pr.loops is not None:  # a closed chain: a perturbed pose may have no closed configuration
            n = 0
        q0, _ = pr.expand(pr.model.default_coordinates()[pr.free][None, :], frames=np.zeros(1, dtype=int))
        z0 = q0[0, pr.free]
        if n <= 0:
            return z0[None, :]
        from ..model.model import ROTATIONAL
        rot = pr.model.motion_types()[pr.free] == ROTATIONAL
        k = 1
        while k < max(n + 1, len(z0) + 1):
            k *= 2
        Hd = np.ones((1, 1))
        while Hd.shape[0] < k:
            Hd = np.block([[Hd, Hd], [Hd, -Hd]])
        signs = Hd[1:n + 1, 1:len(z0) + 1]                                   # (n, nz) of ±1
        Zs = z0 + signs * self.options.perturbation * rot
        lo, hi = pr.lower, pr.upper
        finite = np.isfinite(lo) & np.isfinite(hi)
        span = np.where(finite, hi - lo, 0.0)
        inner_lo = np.where(finite, lo + 0.1 * span, lo)
        inner_hi = np.where(finite, hi - 0.1 * span, hi)
        Zs = np.clip(Zs, inner_lo, inner_hi)
        return np.vstack([np.clip(z0, lo, hi)[None, :], Zs])

    def _global_start(self, frames: np.ndarray, defer: bool = False):
        """Solve ``frames`` (each the first of a run) from every start of :meth:`start_poses`
        in one batched solve and keep, per frame, the lowest objective (the default start unless
        another is lower by more than 1e-9·(1 + J)). Returns (Z of ``frames``, None).

        ``defer``: stop as soon as every frame's default start has converged and return
        (the default starts' solutions, the pending starts): the other starts' remaining
        iterations can then ride along with the next stage's rows (:meth:`_pending_rows`),
        and :meth:`_pick_start` chooses as the undeferred call would have."""
        starts = self.start_poses()
        k = len(starts)
        if k == 1:
            return self._lm(np.repeat(starts, len(frames), axis=0), frames), None
        rows = np.repeat(frames, k)
        # every start gets a few iterations more than the default start needed, then the best
        # start of each frame (by J) is finished if it had not converged yet
        n_it = self.options.start_iterations
        is_default = np.arange(len(rows)) % k == 0
        Zs = self._lm(np.tile(starts, (len(frames), 1)), rows, max_iterations=n_it,
                      stop_when=is_default if defer else None)
        pend = {"frames": frames, "rows": rows, "k": k, "Z": Zs, "open": self.unconverged,
                "left": n_it - self.lm_iterations, "state": tuple(a[self.unconverged] for a in self.lm_state)}
        if not defer or pend["left"] <= 0 or pend["open"].size == 0:
            return self._pick_start(pend), None
        return Zs[is_default], pend

    def _pending_rows(self, pend):
        """(Z, frames, limits, state) of the starts still iterating in ``pend``."""
        o = pend["open"]
        return pend["Z"][o], pend["rows"][o], np.full(o.size, pend["left"]), pend["state"]

    def _pick_start(self, pend, Z_open=None, still_open=None) -> np.ndarray:
        """The best start of each frame of ``pend`` (after the open starts were continued to
        ``Z_open``, of which ``still_open`` (indices into them) are still unconverged)."""
        frames, rows, k = pend["frames"], pend["rows"], pend["k"]
        Zs = pend["Z"].copy()
        open_ = np.zeros(len(rows), dtype=bool)
        if Z_open is None:
            open_[pend["open"]] = True
        else:
            Zs[pend["open"]] = Z_open
            open_[pend["open"][still_open]] = True
        J = self.objective(Zs, rows).reshape(len(frames), k)
        Zs = Zs.reshape(len(frames), k, -1)
        best = J.argmin(axis=1)
        keep_default = J[np.arange(len(frames)), best] >= J[:, 0] - 1e-9 * (1 + np.abs(J[:, 0]))
        best[keep_default] = 0
        self.restarts += int((best > 0).sum())
        out = Zs[np.arange(len(frames)), best]
        unfinished = open_.reshape(len(frames), k)[np.arange(len(frames)), best]
        if unfinished.any():
            out[unfinished] = self._lm(out[unfinished], frames[unfinished])
        if self.options.recombine:
            out = self._recombine(frames, Zs, out)
        return out

    def _subtrees(self):
        """Per joint with free coordinates, parents before children: (its free coordinates as
        indices into Z, the markers in use on the bodies they move, the coordinate tasks on
        coordinates moving only those bodies). Cached."""
        if getattr(self, "_subtree_cache", None) is not None:
            return self._subtree_cache
        pr = self.problem
        kin = self.kin
        moved = kin.body_coord_mask                       # (bodies, coordinates)
        by_joint: dict[str, list[int]] = {}
        for zi, c in enumerate(pr.free):
            by_joint.setdefault(pr.model.coordinates[int(c)].joint, []).append(zi)
        mbody = kin.marker_body[pr.marker_index]
        groups = []
        for zs in by_joint.values():
            bodies = moved[:, pr.free[zs]].any(axis=1)    # bodies the joint moves: its subtree
            on = np.array([b >= 0 and b < len(bodies) and bodies[b] for b in mbody], dtype=bool)
            tasks = np.array([bool(np.all(~moved[:, int(c)] | bodies)) and moved[:, int(c)].any()
                              for c in pr.task_coords], dtype=bool)
            groups.append((int(bodies.sum()), np.array(zs), on, tasks))
        groups.sort(key=lambda g: -g[0])                  # a joint moves more bodies than its children
        self._subtree_cache = [g[1:] for g in groups]
        return self._subtree_cache

    def _recombine(self, frames: np.ndarray, Zs: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Recombine the first frames' starts by subtree: the objective is nearly a sum over the
        branches of the tree (an arm's markers do not depend on the other arm's coordinates), so
        the start that fits one branch best need not fit another. Per frame, each joint's
        coordinates are taken, parents first, from the start whose solution fits that joint's
        subtree (its markers and coordinate tasks) best; where that differs from the chosen
        start, the recombined pose is solved too and kept if its J is lower (by more than
        1e-9·(1 + J)). ``Zs`` (frames, starts, nz): the starts' solutions; ``out`` the chosen."""
        nf, k, nz = Zs.shape
        if k < 2 or nz == 0:
            return out
        pr = self.problem
        rows = np.repeat(frames, k)
        flat = Zs.reshape(nf * k, nz)
        Q, _ = pr.expand(flat, frames=rows)
        X = self._positions(Q)
        w = self._w[rows]
        e2 = 0.5 * w * np.where(w > 0, ((X - self._obs0[rows]) ** 2).sum(axis=2), 0.0)    # (rows, m)
        if pr.task_coords.size:
            d = Q[:, pr.task_coords] - pr.task_targets[rows]
            t2 = 0.5 * self._tw[rows] * d * d
        comp = out.copy()
        for zs, on, tasks in self._subtrees():
            Jsub = e2[:, on].sum(axis=1)
            if pr.task_coords.size and tasks.any():
                Jsub = Jsub + t2[:, tasks].sum(axis=1)
            pick = Jsub.reshape(nf, k).argmin(axis=1)
            comp[:, zs] = Zs[np.arange(nf), pick][:, zs]
        # only a different basin is worth a solve (starts converged to one optimum differ by ~xtol)
        differ = np.flatnonzero(np.abs(comp - out).max(axis=1) > 1e3 * self.options.xtol)
        if differ.size == 0:
            return out
        zc = self._lm(comp[differ], frames[differ])
        Jc = self.objective(zc, frames[differ])
        Jo = self.objective(out[differ], frames[differ])
        better = _lower(Jc, Jo)
        if better.any():
            out = out.copy()
            out[differ[better]] = zc[better]
            self.restarts += int(better.sum())
        return out

    def _check_neighbours(self, Z: np.ndarray, runs: list, passes: int = 50) -> np.ndarray:
        """Per frame, the objective must not be above what its neighbours' solutions give:
        a frame whose J at the previous (or next) frame's solution is lower than at its own,
        or whose solution jumps away from its predecessor's, is re-solved from that neighbour
        and keeps the better result. Repeated (all flagged frames batched) until no frame
        changes, so a better basin spreads along the run."""
        pairs = [(r[1:], r[:-1]) for r in runs if len(r) > 1] + [(r[:-1], r[1:]) for r in runs if len(r) > 1]
        if not pairs:
            return Z
        f_all = np.concatenate([p[0] for p in pairs])
        n_all = np.concatenate([p[1] for p in pairs])
        fwd = np.concatenate([p[0] for p in pairs[:len(pairs) // 2]])
        d = np.abs(np.diff(Z[np.concatenate(runs)], axis=0))
        scale = np.median(d, axis=0) * 20 + 0.02 if len(d) else 0.02
        for _ in range(passes):
            Jown, Jn = self._objective_pairs(Z, f_all, n_all)
            flag = _lower(Jn, Jown)
            jump = (np.abs(Z[f_all] - Z[n_all]) > scale).any(axis=1)
            flag |= jump & (np.arange(len(f_all)) < len(fwd))
            if not flag.any():
                break
            fr, nb = f_all[flag], n_all[flag]
            zs = self._lm(Z[nb], fr, warm=True)
            Jz = self.objective(zs, fr)
            # one candidate per frame: the lowest
            order = np.lexsort((Jz, fr))
            fr, zs, Jz = fr[order], zs[order], Jz[order]
            first = np.r_[True, fr[1:] != fr[:-1]]
            fr, zs, Jz = fr[first], zs[first], Jz[first]
            cur = self.objective(Z[fr], fr)
            better = _lower(Jz, cur)
            if not better.any():
                break
            Z[fr[better]] = zs[better]
            self.restarts += int(better.sum())
        return Z
