"""The suite's own rules (issue 14 item 5): a test can fail. No runtime ``pytest.xfail`` (it turns a
failure into a pass-like outcome at run time), every ``xfail`` marker strict with a reason, no
``importorskip`` (our modules and the core dependencies are installed; a missing one is a broken install),
no ``pytest.skip``."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = sorted((ROOT / "tests").glob("*.py"))

# xfail markers still awaiting strict=True, each with its owner (none left: the service's landing from a
# hold, issue 14, lands: 23 of 23 loopback runs on 2026-12-20, and its test is a plain test again)
NOT_YET_STRICT: set[tuple[str, str]] = set()


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    def called(c: ast.Call) -> str:
        f = c.func
        return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and called(n) == name]


def _where(path: Path, node: ast.AST) -> str:
    return f"{path.name}:{getattr(node, 'lineno', '?')}"


def test_no_runtime_xfail_skip_or_importorskip() -> None:
    bad = []
    for p in TESTS:
        if p.name == Path(__file__).name:
            continue
        tree = ast.parse(p.read_text())
        for c in _calls(tree, "xfail"):
            if isinstance(c.func, ast.Attribute) and isinstance(c.func.value, ast.Name) \
                    and c.func.value.id == "pytest":           # pytest.xfail(...), not pytest.mark.xfail
                bad.append(("runtime xfail", _where(p, c)))
        bad += [("importorskip", _where(p, c)) for c in _calls(tree, "importorskip")]
        bad += [("skip", _where(p, c)) for c in _calls(tree, "skip")]
        bad += [("skipif", _where(p, c)) for c in _calls(tree, "skipif")]
    assert not bad, bad


def test_every_xfail_marker_is_strict_with_a_reason() -> None:
    loose = []
    for p in TESTS:
        tree = ast.parse(p.read_text())
        for fn in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
            for dec in fn.decorator_list:
                if not (isinstance(dec, ast.Call) and isinstance(dec.func, ast.Attribute)
                        and dec.func.attr == "xfail"):
                    continue
                kw = {k.arg: k.value for k in dec.keywords}
                strict = isinstance(kw.get("strict"), ast.Constant) and kw["strict"].value is True
                reason = kw.get("reason")
                if (p.name, fn.name) in NOT_YET_STRICT:
                    continue
                if not strict or reason is None:
                    loose.append(f"{p.name}::{fn.name}")
    assert not loose, f"xfail markers need strict=True and a reason naming the condition: {loose}"
