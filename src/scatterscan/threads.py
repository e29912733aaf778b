"""Independent work per camera in threads (images, trails, the fit's pixel selection).

The Numba kernels such work runs are compiled ``nogil=True`` and are not ``parallel``
(``docs/decisions.md``, "Threads per camera"): two cameras' searches run on two cores,
and a batch worker of one thread stays serial.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["camera_threads", "per_camera", "per_camera_or_raise"]

K = TypeVar("K")


def camera_threads(n: int) -> int:
    """Threads for ``n`` cameras' independent work: one per camera, at most Numba's
    thread count (the cores this process may use: 1 in a batch worker of one thread,
    so nothing is oversubscribed)."""
    import numba

    return max(1, min(n, numba.get_num_threads()))


def per_camera(fn: Callable[[K], Any], names: Sequence[K]) -> dict[K, tuple[bool, Any]]:
    """``fn(name)`` for every camera, in threads when cores allow: ``name -> (True,
    result)`` or ``(False, exception)``, in the order of ``names``. The results do not
    depend on the threads (each camera's work is its own)."""

    def call(n: K) -> tuple[bool, Any]:
        try:
            return True, fn(n)
        except Exception as e:  # noqa: BLE001 - handed back to the caller, in order
            return False, e

    k = camera_threads(len(names))
    if k == 1:
        return {n: call(n) for n in names}
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=k) as pool:
        return dict(zip(names, pool.map(call, names), strict=True))


def per_camera_or_raise(fn: Callable[[K], Any], names: Sequence[K]) -> dict[K, Any]:
    """:func:`per_camera`, raising the first camera's exception (in the order of ``names``)."""
    out = {}
    for n, (ok, r) in per_camera(fn, names).items():
        if not ok:
            raise r
        out[n] = r
    return out
