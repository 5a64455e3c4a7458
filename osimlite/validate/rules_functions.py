"""Function rules (OSL402-OSL406, and OSL305 for function features osimlite does not evaluate).

Every function element of a model is checked wherever it is (joints, couplers, muscles); the
slots that must hold a function (TransformAxis, ``<function>`` wrappers, couplers) are checked
for unknown function types.
"""
from __future__ import annotations

import math

import numpy as np

from ..model.functions import FUNCTION_TAGS, GCVSpline
from .findings import Reporter
from .model_xml import ModelXml
from .xmldoc import element_path, kids, leaf_text, numbers

_XY_FUNCS = {"SimmSpline": 2, "NaturalCubicSpline": 2, "natCubicSpline": 2, "PiecewiseLinearFunction": 2,
             "PiecewiseConstantFunction": 1, "GCVSpline": None}
_FUNC_WRAPPERS = ("function", "coupled_coordinates_function", "prescribed_function")


def check_functions(mx: ModelXml, rep: Reporter) -> None:
    """OSL402-OSL406 (and OSL305 for unsupported function features) on every function element."""
    f = mx.doc.file
    parts = [c for c in kids(mx.model_el) if c.tag != "defaults"]     # <defaults> holds templates
    for wrapper in (w for part in parts for w in part.iter(*_FUNC_WRAPPERS)):
        inner = kids(wrapper)
        w = element_path(wrapper)
        if not inner:
            txt = (wrapper.text or "").strip()
            if txt:
                rep.add("OSL406", f"<{wrapper.tag}> holds text {txt[:40]!r}; expected a function element", f,
                        wrapper.sourceline, w)
            continue
        if wrapper.tag == "function" and wrapper.get("name") is not None:
            continue
        if len(inner) > 1:
            rep.add("OSL406", f"<{wrapper.tag}> holds {len(inner)} elements "
                    f"({', '.join(k.tag for k in inner)}); expected exactly one function", f, wrapper.sourceline, w)
        if inner[0].tag not in FUNCTION_TAGS:
            rep.add("OSL405", f"<{wrapper.tag}> holds <{inner[0].tag}>, which is not a known function type; "
                    f"expected one of {', '.join(FUNCTION_TAGS)}", f, inner[0].sourceline, w)
    for ta in (t for part in parts for t in part.iter("TransformAxis")):
        for c in kids(ta):
            if c.tag in ("coordinates", "axis", "function"):
                continue
            if (c.get("name") == "function" or c.tag[:1].isupper()) and c.tag not in FUNCTION_TAGS:
                rep.add("OSL405", f"TransformAxis {ta.get('name')!r} holds <{c.tag}>, which is not a known function "
                        f"type; expected one of {', '.join(FUNCTION_TAGS)}", f, c.sourceline, element_path(ta))
    for c in mx.members.get("ConstraintSet", []):
        if c.tag != "CoordinateCouplerConstraint":
            continue
        w = next((k for k in kids(c.el) if k.tag == "coupled_coordinates_function"), None)
        if w is None:
            w = next((k for k in kids(c.el) if k.get("name") == "coupled_coordinates_function"), None)
        if w is None or (w.tag == "coupled_coordinates_function" and not kids(w)):
            rep.add("OSL406", f"CoordinateCouplerConstraint {c.name!r} has no coupled_coordinates_function; "
                    "expected the function relating the dependent to the independent coordinate(s)", f,
                    (w if w is not None else c.el).sourceline, f"{c.path}/coupled_coordinates_function")
    for fel in (e for part in parts for e in part.iter(*FUNCTION_TAGS)):
        _check_function(fel, f, rep)


def _fnums(fel, tag, f, rep, w, default=None) -> list[float] | None:
    el, txt = leaf_text(fel, tag)
    if el is None:
        return default
    v = numbers(txt)
    if v is None:
        rep.add("OSL406", f"<{fel.tag}>: <{tag}> must hold numbers, got {txt[:60]!r}", f, el.sourceline, w)
        return None
    if not all(math.isfinite(x) for x in v):
        rep.add("OSL406", f"<{fel.tag}>: <{tag}> must hold finite numbers, got {txt[:60]!r}", f, el.sourceline, w)
        return None
    return v


def _scalar(fel, tag, f, rep, w, default: float) -> float | None:
    v = _fnums(fel, tag, f, rep, w, [default])
    if v is None:
        return None
    if len(v) != 1:
        rep.add("OSL406", f"<{fel.tag}>: <{tag}> must hold one number, got {len(v)}", f, fel.sourceline, w)
        return None
    return v[0]


def _arity(fel) -> int | None:
    """Number of arguments the slot holding function ``fel`` passes (None when unknown)."""
    for anc in fel.iterancestors():
        if anc.tag == "TransformAxis":      # a function of as many arguments as the axis has coordinates
            return max(1, len((leaf_text(anc, "coordinates")[1] or "").split()))
        if anc.tag == "prescribed_function":
            return 1
        if anc.tag == "coupled_coordinates_function":
            owner = anc.getparent()
            names = (leaf_text(owner, "independent_coordinate_names")[1] or "").split() if owner is not None else []
            return len(names) or None
        if anc.tag in ("Coordinate", "CustomJoint", "Model"):
            return None
    return None


def _check_function(fel, f: str, rep: Reporter) -> None:
    tag = fel.tag
    w = element_path(fel)
    line = fel.sourceline
    if fel.get("file"):
        rep.add("OSL305", f"<{tag} file={fel.get('file')!r}>: functions read from separate files are not evaluated "
                "by osimlite", f, line, w)
        return
    if tag in _XY_FUNCS:
        x = _fnums(fel, "x", f, rep, w, [])
        y = _fnums(fel, "y", f, rep, w, [])
        min_n = _XY_FUNCS[tag]
        if tag == "GCVSpline":
            m = _scalar(fel, "half_order", f, rep, w, 0.0)
            ev = _scalar(fel, "error_variance", f, rep, w, 0.0)
            if m is not None and (m != int(m) or not 1 <= m <= 4):
                rep.add("OSL406", f"<GCVSpline>: half_order must be 1, 2, 3 or 4, got {m:g}", f, line, w)
                m = None
            min_n = 2 * int(m) if m else 2
        if x is None or y is None:
            return
        if len(x) != len(y):
            rep.add("OSL403", f"<{tag}>: <x> has {len(x)} values but <y> has {len(y)}; expected the same number", f,
                    line, w)
        n = min(len(x), len(y))
        if n < min_n:
            rep.add("OSL404", f"<{tag}> has {n} point(s); expected at least {min_n}", f, line, w)
        d = np.diff(np.asarray(x, float))
        bad = np.flatnonzero(~(d > 0))
        if bad.size:
            k = int(bad[0])
            rep.add("OSL402", f"<{tag}>: x must be strictly increasing, but x[{k}] = {x[k]:g} is followed by "
                    f"x[{k + 1}] = {x[k + 1]:g}", f, line, w)
        elif tag == "GCVSpline" and m and ev and len(x) == len(y) and n >= min_n:
            # a smoothing / GCV fit: OpenSim 4.6 never finishes some (GCVSPL's search runs to its largest p)
            try:
                GCVSpline(np.asarray(x, float), np.asarray(y, float), int(m), ev)
            except ValueError as exc:
                rep.add("OSL406", f"<GCVSpline>: {exc}", f, line, w)
    elif tag == "LinearFunction":
        c = _fnums(fel, "coefficients", f, rep, w, [1.0, 0.0])
        nargs = _arity(fel)
        if c is not None and nargs is not None and len(c) != nargs + 1:
            what = "slope and intercept" if nargs == 1 else f"{nargs} slopes and an intercept"
            rep.add("OSL406", f"<LinearFunction>: a function of {nargs} coordinate(s) needs {nargs + 1} coefficients "
                    f"({what}), got {len(c)}", f, line, w)
        elif c is not None and len(c) < 2:
            rep.add("OSL406", f"<LinearFunction>: <coefficients> must hold slope and intercept (2 numbers), got "
                    f"{len(c)}", f, line, w)
    elif tag == "PolynomialFunction":
        c = _fnums(fel, "coefficients", f, rep, w, [1.0])
        if c is not None and not c:
            rep.add("OSL406", "<PolynomialFunction>: <coefficients> is empty; expected at least one number", f, line, w)
    elif tag == "Constant":
        _scalar(fel, "value", f, rep, w, 0.0)
    elif tag == "Sine":
        for p in ("amplitude", "omega", "phase", "offset"):
            _scalar(fel, p, f, rep, w, 0.0)
    elif tag == "StepFunction":
        t0 = _scalar(fel, "transition_start_time", f, rep, w, 0.99)
        t1 = _scalar(fel, "transition_end_time", f, rep, w, 1.01)
        _scalar(fel, "start_value", f, rep, w, 0.0)
        _scalar(fel, "end_value", f, rep, w, 1.0)
        if t0 is not None and t1 is not None and t0 == t1:
            rep.add("OSL406", f"<StepFunction>: transition_start_time equals transition_end_time ({t0:g}); expected "
                    "a transition of non-zero length", f, line, w)
    elif tag == "MultiplierFunction":
        _scalar(fel, "scale", f, rep, w, 1.0)
        inner = [c for c in kids(fel) if c.tag == "function" and kids(c)] + \
                [c for c in kids(fel) if c.tag in FUNCTION_TAGS or c.get("name") == "function"]
        if not inner:
            rep.add("OSL406", "<MultiplierFunction> has no inner <function>; expected one function to scale", f,
                    line, w)
