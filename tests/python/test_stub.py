"""The type stub python/grf_rs/_native.pyi matches the built extension: the same public names,
for every function and method the same parameters as its signature in the module, and mypy's
stubtest (which imports the module and compares kinds, defaults and classes) finds no issue."""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
from pathlib import Path

import grf_rs._native as native

STUB = Path(__file__).resolve().parents[2] / "python" / "grf_rs" / "_native.pyi"


def _stub_params(fn: ast.FunctionDef) -> list[str]:
    a = fn.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    if a.vararg:
        names.append("*" + a.vararg.arg)
    if a.kwarg:
        names.append("**" + a.kwarg.arg)
    return [n for n in names if n not in ("self", "cls")]


def _module_params(obj: object) -> list[str] | None:
    text = getattr(obj, "__text_signature__", None)
    if not text:
        return None
    sig = inspect.Signature.from_callable(obj)  # type: ignore[arg-type]
    out = []
    for p in sig.parameters.values():
        if p.name in ("self", "$self"):
            continue
        prefix = {p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "")
        out.append(prefix + p.name)
    return out


def _stub() -> dict[str, object]:
    """{name: FunctionDef | {member: FunctionDef | None} for classes | None for constants}."""
    tree = ast.parse(STUB.read_text())
    out: dict[str, object] = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            out[node.name] = node
        elif isinstance(node, ast.ClassDef):
            out[node.name] = {m.name: m for m in node.body if isinstance(m, ast.FunctionDef)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if not node.target.id.startswith("_"):
                out[node.target.id] = None
    return out


def test_stub_names_the_modules_public_api_and_nothing_else() -> None:
    stub = _stub()
    public = {n for n in dir(native) if not n.startswith("_")}
    assert set(stub) == public
    for name, members in stub.items():
        if not isinstance(members, dict):
            continue
        cls = getattr(native, name)
        real = {m for m in dir(cls) if not m.startswith("_")}
        assert set(members) - {"__new__"} == real, name


def test_stub_parameters_match_the_signatures() -> None:
    checked = 0
    for name, entry in _stub().items():
        obj = getattr(native, name)
        pairs = []
        if isinstance(entry, ast.FunctionDef):
            pairs.append((name, entry, obj))
        elif isinstance(entry, dict):
            for member, fn in entry.items():
                target = obj if member == "__new__" else getattr(obj, member)
                pairs.append((f"{name}.{member}", fn, target))
        for label, fn, target in pairs:
            params = _module_params(target)
            if params is None:  # a property or a class without a text signature
                continue
            assert _stub_params(fn) == params, label
            checked += 1
    assert checked >= 30


def test_mypy_stubtest_finds_the_stub_consistent_with_the_module(tmp_path: Path) -> None:
    # Run outside the repository, so no project configuration is picked up.
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "grf_rs._native"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
