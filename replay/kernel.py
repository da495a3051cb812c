"""Which build of the C++ extension runs the EKF on this machine.

On x86-64 the extension is built twice from the same source (CMakeLists.txt):
``nav_tune._native`` for any x86-64 CPU, and ``nav_tune._native_x86_64_v3`` for CPUs with
the x86-64-v3 instructions (AVX2, FMA, BMI2: Intel Haswell, AMD Zen and later), where the
replay runs about a fifth faster (bench/bench_replay.py). The faster build is chosen when
the CPU has those instructions; ``NAV_TUNE_KERNEL`` overrides the choice:

* ``auto`` (default): x86-64-v3 where the CPU and the installation have it, else baseline;
* ``baseline``: always ``nav_tune._native``;
* ``x86-64-v3``: that build, or an error saying why it cannot run here.

The variable is read once, at the first replay of the process (:func:`forced` switches
kernels within a process, for benchmarks and tests; it is not thread-safe).

The two builds compute the same equations in the same order, but the x86-64-v3 build fuses
multiply-adds (one rounding instead of two), so their results differ in the last bits
(relative 1e-15 per operation, ~1e-12 after a 30-minute replay). Each is deterministic:
the same log gives the same bytes on the same kernel. The summary of a replay names the
kernel it ran on.

Everything that makes EKF objects (:class:`FilterConfig.to_native`, the replay driver, the
step-by-step ``Ekf``) takes them from :func:`native` so that they come from one build:
the two builds' classes are distinct types. :class:`NativeModule` types what it returns
(the interface ``nav_tune/_native.pyi`` declares), so callers need no cast.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import os
from collections.abc import Iterator
from typing import Final, Protocol

from nav_tune import _native
from nav_tune.errors import NavTuneError

ENV_VAR: Final = "NAV_TUNE_KERNEL"
BASELINE: Final = "baseline"
X86_64_V3: Final = "x86-64-v3"
CHOICES: Final = ("auto", BASELINE, X86_64_V3)
_V3_MODULE: Final = "nav_tune._native_x86_64_v3"


class NativeModule(Protocol):
    """The EKF part of an extension build's interface, as ``nav_tune/_native.pyi`` types it.

    Both builds are modules of that interface (the x86-64-v3 one has no stub of its own:
    it is the same source); mypy checks ``nav_tune._native`` against this protocol where
    :func:`_selected` returns it. The members are the classes callers construct.
    """

    EkfConfig: type[_native.EkfConfig]
    Ekf: type[_native.Ekf]
    Replayer: type[_native.Replayer]
    ReplayInputs: type[_native.ReplayInputs]
    ImuSeries: type[_native.ImuSeries]
    Vector3Series: type[_native.Vector3Series]
    RangeSeries: type[_native.RangeSeries]
    ScalarSeries: type[_native.ScalarSeries]


def _load_v3() -> NativeModule | str:
    """The x86-64-v3 build, or why it cannot run here."""
    if not _native.cpu_has_x86_64_v3():
        return "this CPU lacks the x86-64-v3 instructions (AVX2, FMA, BMI2)"
    try:
        return importlib.import_module(_V3_MODULE)
    except ImportError as exc:
        return f"this installation has no x86-64-v3 build ({exc})"


@functools.cache
def _selected() -> tuple[str, NativeModule]:
    wanted = os.environ.get(ENV_VAR, "auto").strip().lower() or "auto"
    if wanted not in CHOICES:
        raise NavTuneError(f"{ENV_VAR}={wanted!r}: expected one of {', '.join(CHOICES)}")
    if wanted == BASELINE:
        return BASELINE, _native
    v3 = _load_v3()
    if not isinstance(v3, str):
        return X86_64_V3, v3
    if wanted == X86_64_V3:
        raise NavTuneError(f"{ENV_VAR}={X86_64_V3}: {v3}")
    return BASELINE, _native


def native() -> NativeModule:
    """The extension module the EKF runs in (same interface as ``nav_tune._native``)."""
    return _selected()[1]


def name() -> str:
    """The kernel :func:`native` is: ``"x86-64-v3"`` or ``"baseline"``."""
    return _selected()[0]


def available() -> tuple[str, ...]:
    """The kernels that can run here: ``baseline``, and ``x86-64-v3`` where it loads."""
    return (BASELINE, X86_64_V3) if not isinstance(_load_v3(), str) else (BASELINE,)


@contextlib.contextmanager
def forced(choice: str) -> Iterator[None]:
    """Within the block, the EKF runs on ``choice`` (a ``NAV_TUNE_KERNEL`` value), as if the
    variable were set (benchmarks and tests compare the kernels in one process)."""
    before = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = choice
    _selected.cache_clear()
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = before
        _selected.cache_clear()
