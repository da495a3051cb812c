"""Refuse imports of the mapped stage folders under their bare names.

The stage folders (``parsers/``, ``sim/``, ``replay/``, ``smoother/``, ``tuning/``,
``reports/``: pyproject.toml's ``wheel.packages``) live at the top of
the repository but install as ``nav_tune.parsers`` and so on. Importing one as
a bare ``parsers`` (for example from a script run in the repository root)
would create a second, distinct module tree; this check turns that mistake
into an immediate, explained error.
"""

from __future__ import annotations


def require_package_name(module_name: str, expected: str) -> None:
    """Raise ImportError unless ``module_name`` (a package's ``__name__``) is ``expected``."""
    if module_name != expected:
        msg = (
            f"{module_name!r} must be imported as {expected!r}: the folder is mapped into "
            "the nav_tune package (install the project, then `import " + expected + "`)"
        )
        raise ImportError(msg)
