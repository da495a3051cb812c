"""The committed stub ``nav_tune/_native.pyi`` against the extension it types: the same
classes and functions, each class with the same public members, and both builds of the
extension alike (``nav_tune.replay.kernel`` hands out either under the stub's types)."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from nav_tune import _native

STUB = Path(__file__).resolve().parent.parent / "nav_tune" / "_native.pyi"


def _stub() -> tuple[dict[str, ast.ClassDef], set[str]]:
    """The stub's classes by name and its top-level function names."""
    tree = ast.parse(STUB.read_text(encoding="utf-8"))
    classes = {node.name: node for node in tree.body if isinstance(node, ast.ClassDef)}
    functions = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    return classes, functions


def _members(node: ast.ClassDef) -> set[str]:
    """Names a stub class declares: methods, properties and annotated attributes."""
    names = {item.name for item in node.body if isinstance(item, ast.FunctionDef)}
    names |= {
        item.target.id
        for item in node.body
        if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
    }
    return names


def _public(module: object) -> dict[str, object]:
    return {k: v for k, v in vars(module).items() if not k.startswith("_")}


def test_the_stub_declares_every_class_and_function_of_the_extension_and_nothing_else() -> None:
    classes, functions = _stub()
    bound = _public(_native)
    assert set(classes) == {k for k, v in bound.items() if isinstance(v, type)}
    assert functions == {k for k, v in bound.items() if callable(v) and not isinstance(v, type)}


@pytest.mark.parametrize("name", sorted(_stub()[0]))
def test_each_stub_class_declares_the_bound_members(name: str) -> None:
    cls = getattr(_native, name)
    declared = _members(_stub()[0][name])
    bound = {k for k in vars(cls) if not k.startswith("_")}
    assert {k for k in declared if not k.startswith("_")} == bound, name
    assert ("__len__" in declared) == ("__len__" in vars(cls)), name
    if "__init__" not in declared:  # made by the extension only (a result, a record)
        with pytest.raises(TypeError):
            cls()


def test_both_builds_have_one_interface() -> None:
    try:
        v3 = importlib.import_module("nav_tune._native_x86_64_v3")
    except ImportError:
        pytest.skip("this installation has no x86-64-v3 build")
    assert set(_public(v3)) == set(_public(_native))
    for name, cls in _public(_native).items():
        if isinstance(cls, type):
            assert set(vars(getattr(v3, name))) == set(vars(cls)), name
