"""Every public function and class of fsw.design is documented (python-control's habit)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import fsw.design


def test_every_public_callable_has_a_docstring() -> None:
    missing = []
    for info in pkgutil.iter_modules(fsw.design.__path__):
        module = importlib.import_module(f"fsw.design.{info.name}")
        assert module.__doc__, f"module fsw.design.{info.name} has no docstring"
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            doc = obj.__doc__ or ""
            if not doc.strip() or (inspect.isclass(obj) and doc.startswith(f"{name}(")):  # dataclass default
                missing.append(f"{module.__name__}.{name}")
    assert not missing, f"undocumented: {missing}"
