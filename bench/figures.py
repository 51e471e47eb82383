"""How a benchmark figure is written down, printed and judged (``bench.run``, ``tools/results_page.py``).

* ``stats(values)``: a repeated measurement, its median and [min, max] (and the repeats);
* ``target(value, op, threshold)``: a raw figure with its target, "met" or "MISSED" (a repeated figure is
  judged on its median; no number, e.g. a failed landing, is MISSED);
* ``flatten(figures)``: a section's nested figures as ``a/b/c`` keys, repeats and targets kept whole;
* ``fmt(value)``: one figure as text.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

OPS = (">=", "<=")


def _sig(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}")


def stats(values: Sequence[float]) -> dict[str, Any]:
    """A repeated measurement: its median, [min, max] and the repeats themselves (6 significant digits)."""
    if not values:
        raise ValueError("stats() of no values")
    vs = [float(v) for v in values]
    return {"median": _sig(statistics.median(vs)), "min": _sig(min(vs)), "max": _sig(max(vs)),
            "n": len(vs), "values": [_sig(v) for v in vs]}


def is_stats(v: Any) -> bool:
    return isinstance(v, dict) and {"median", "min", "max", "n"} <= v.keys()


def is_target(v: Any) -> bool:
    return isinstance(v, dict) and {"value", "target", "status"} <= v.keys()


def raw_value(v: Any) -> float | None:
    """The number a target is judged on: the figure itself, or a repeated figure's median."""
    if is_stats(v):
        return float(v["median"])
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def target(value: Any, op: str, threshold: float, unit: str = "") -> dict[str, Any]:
    """A raw figure with its target: ``{"value", "target", "status"}``, status "met" or "MISSED" (also
    MISSED when there is no number to judge: a failed measurement does not meet a target)."""
    if op not in OPS:
        raise ValueError(f"target op must be one of {OPS}, got {op!r}")
    x = raw_value(value)
    met = x is not None and (x >= threshold if op == ">=" else x <= threshold)
    sep = "" if unit in ("", "x") else " "
    return {"value": value, "target": f"{op} {threshold:.4g}{sep}{unit}",
            "status": "met" if met else "MISSED"}


def fmt(v: Any) -> str:
    """One figure as text: numbers to 4 significant digits, repeats as "median [min, max] (n = N)",
    targets as "value (target >= X: met)"."""
    if is_target(v):
        return f"{fmt(v['value'])}  (target {v['target']}: {v['status']})"
    if is_stats(v):
        if v["n"] == 1:
            return f"{fmt(v['median'])} (n = 1)"
        return f"{fmt(v['median'])} [{fmt(v['min'])}, {fmt(v['max'])}] (median, n = {v['n']})"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def flatten(figures: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(key, figure) pairs of a section's figures: nested dicts become ``outer/inner`` keys; a repeat
    (``stats``) or a target stays one figure."""
    for k, v in figures.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v and not (is_stats(v) or is_target(v)):
            yield from flatten(v, key + "/")
        else:
            yield key, v


def targets(figures: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """Every (key, target) in a section's figures."""
    return [(k, v) for k, v in flatten(figures) if is_target(v)]
