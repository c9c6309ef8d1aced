"""Names a package exports but loads on first use (PEP 562): `kaoffline`, `kaoffline.rl` and
`kaoffline.annotate` keep torch and the predictor out of the imports that do not need them."""

from __future__ import annotations

import importlib


def lazy_exports(package: str, where: dict[str, str]):
    """A module `__getattr__` for `package` giving each name of `where` from its submodule
    (`{name: submodule}`, the submodule relative to the package)."""

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{where[name]}"), name)

    return __getattr__
