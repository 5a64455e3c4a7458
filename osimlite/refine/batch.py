"""Several trials of one model solved as one batched IK problem.

The refinement solves many trials of the same working model again and again: the before/after
scoring of every trial, and the validation trials' warm re-solve after every iteration. Solved
one by one, each call pays NumPy's per-call cost for a few dozen frames (the validation trials
are tracked on every 8th frame); stacked, the frames of all trials share the array operations.
The stacking is :func:`osimlite.ik.solve_ik_many`'s (``ik.result._stack_problems``: the union
of the trials' markers, per-frame weights that are zero for a marker a trial does not use, each
trial one segment solved from its own first frame), so each trial's solution is the one a solve
of that trial alone gives, to the solver's tolerance. Models whose IK carries per-frame state
the stack does not hold (Point/Weld constraints, a finite constraint weight, prescribed
coordinates) get one solver per trial: the same results, without the batching gain.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..ik.problem import IKProblem
from ..ik.result import _stack_problems
from ..ik.solver import BatchSolver
from .resolve import NewtonResolve


def stackable(problems: Sequence[IKProblem]) -> bool:
    """Whether ``problems`` (all of one model) can share one stacked solve."""
    if len(problems) < 2:
        return False
    p0 = problems[0]
    for p in problems:
        if p.loops is not None or p.penalty is not None or p.prescribed.size:
            return False
        if p.model is not p0.model or not (np.array_equal(p.free, p0.free) and np.array_equal(p.fixed, p0.fixed)):
            return False
    return True


class TrialStack:
    """Trials of one model (their :class:`IKProblem`) solved together.

    ``problems[k]`` keeps its own frames and markers; :meth:`Z` gives trial k's (T_k, nz)
    solution. Solvers are grouped: one stacked solver for all trials when they can be stacked
    (:func:`stackable`), else one per trial."""

    def __init__(self, problems: Sequence[IKProblem]):
        self.problems = list(problems)
        self._build()

    def _build(self, Zs: Sequence[np.ndarray | None] | None = None) -> None:
        """(Re)build the solvers; ``Zs``: each trial's current solution to keep (or None)."""
        probs = self.problems
        if stackable(probs):
            stacked, w, tw, segments = _stack_problems(probs)
            groups = [(BatchSolver(stacked, frame_weights=w, task_weights=tw, segments=segments),
                       list(range(len(probs))), segments)]
        else:
            groups = [(BatchSolver(p), [k], [(0, p.n_frames)]) for k, p in enumerate(probs)]
        self.groups = groups
        self.resolvers = [NewtonResolve(s) for s, _, _ in groups]
        self.where = {}
        for gi, (_, members, segments) in enumerate(groups):
            for k, seg in zip(members, segments):
                self.where[k] = (gi, seg[0], seg[1])
        if Zs is not None:
            for s, members, segments in groups:
                if all(Zs[k] is not None for k in members):
                    s.Z = np.vstack([Zs[k] for k in members])

    def __len__(self) -> int:
        return len(self.problems)

    def Z(self, k: int) -> np.ndarray:
        """Trial k's current solution (a view into its group's)."""
        gi, a, b = self.where[k]
        return self.groups[gi][0].Z[a:b]

    def solve(self, starts: Sequence[np.ndarray | None] | None = None) -> list[np.ndarray]:
        """Full IK of every trial: warm (LM) from ``starts[k]`` when every trial of a group has
        a start of its own frame count, else cold. Returns each trial's solution."""
        for s, members, _ in self.groups:
            Z0 = None
            if starts is not None and all(starts[k] is not None and np.shape(starts[k])[0] == self.problems[k].n_frames
                                          for k in members):
                Z0 = np.vstack([np.asarray(starts[k], float) for k in members])
            s.Z = s.solve(Z0) if Z0 is not None else s.solve()
        return [self.Z(k) for k in range(len(self))]

    def warm_resolve(self, xtol: float | None = None) -> list[bool]:
        """Chord-Newton re-solve of every trial from its last solution after the model's markers
        moved (:class:`NewtonResolve`; ``xtol``: its step tolerance instead of the solver's). A
        trial whose re-solve is not finite keeps its last solution; returns, per trial, whether
        its re-solve was finite."""
        ok = [True] * len(self)
        for (s, members, segments), resolve in zip(self.groups, self.resolvers):
            Z_old = s.Z
            with np.errstate(over="ignore", invalid="ignore"):
                Z = resolve(Z_old, xtol)
            Z = np.array(Z, copy=True)
            for k, (a, b) in zip(members, segments):
                if not np.isfinite(Z[a:b]).all():
                    Z[a:b] = Z_old[a:b]
                    ok[k] = False
            s.Z = Z
        return ok

    def remove(self, k: int) -> None:
        """Drop trial k (later trials move down by one), keeping the others' solutions."""
        Zs = [np.array(self.Z(j)) for j in range(len(self)) if j != k]
        del self.problems[k]
        self._build(Zs)
