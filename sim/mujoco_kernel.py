"""The MuJoCo biped's inner loop, compiled: steps of a standing biped without the GIL.

``BipedSim._advance`` runs its control law in Python between ``mj_step1`` and ``mj_step2``.
In a lab worker that loop shared one GIL with viser's thread, and the MuJoCo bindings
release and take back the GIL around every call: each release handed it to viser's thread,
and the step waited for it back (README, "Lab capacity", has the figures).
Two remedies, both calling the same C functions of libmujoco:

- ``c_steps``: ``mj_step1`` and ``mj_step2`` through ctypes, which keeps the GIL (and skips
  the bindings' per-call work). Every step the Python loop takes goes this way.
- ``stand``: the commonest stretch, a standing biped with no sensor noise, no push ending
  and no support rising in it, compiled by numba. The same control law, the same float
  operations in the same order (``tests/test_mujoco.py`` checks the records bit for bit
  against the Python loop), and no GIL at all: the physics of one session runs beside the
  Python work of the others. It stops after the step on which the biped falls; the Python
  loop does the rest.

Neither path has the bindings' error handling, which turns an ``mju_error`` into a Python
exception: mj_step's only error is its arena running out, and this model's contacts use a
small part of it at most (``tests/test_mujoco.py`` bounds it below 1 %). Where libmujoco or
numba is not found, the bindings do it all (``c_steps`` returns them; ``kernel()`` None).
"""

from __future__ import annotations

import ctypes
import functools
import glob
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

FELL, BLOWN = 1, 2  # what ``stand`` returns when it stopped at a fall (else 0)


@functools.cache
def _libmujoco() -> ctypes.PyDLL | None:
    """libmujoco as a ``ctypes.PyDLL`` (its calls keep the GIL), or None where the wheel
    lays it out otherwise."""
    import mujoco

    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not found:
        return None
    lib = ctypes.PyDLL(found[0])
    for name in ("mj_step1", "mj_step2"):
        f = getattr(lib, name)
        f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_void_p], None
    return lib


def c_steps(model: Any, data: Any, bindings: bool = False) -> tuple[Callable[[], None], Callable[[], None]]:
    """``mj_step1(model, data)`` and ``mj_step2(model, data)`` as calls of no argument; the
    bindings' own where asked (or where libmujoco is not found)."""
    lib: Any = None if bindings else _libmujoco()
    if lib is None or not hasattr(data, "_address"):
        import mujoco  # the bindings, which take the objects themselves

        lib = mujoco
    else:
        model, data = model._address, data._address
    return functools.partial(lib.mj_step1, model, data), functools.partial(lib.mj_step2, model, data)


def time_view(data: Any) -> np.ndarray | None:
    """A one-element array on ``data.time`` (mjData's ``time``, just before ``energy``), or
    None if the layout is not that: checked by writing through the array."""
    if not hasattr(data, "_address"):
        return None
    view = np.ctypeslib.as_array((ctypes.c_double * 1).from_address(data.energy.ctypes.data - 8))
    saved = data.time
    try:
        for probe in (12345.678, -0.5):
            view[0] = probe
            if data.time != probe:
                return None
    finally:
        data.time = saved
    return view


def _compile() -> Callable[..., tuple[int, float, float, int]] | None:
    lib = _libmujoco()
    try:
        from numba import njit
    except ImportError:  # pragma: no cover - numba is a dependency; a build without it still runs
        return None
    if lib is None:
        return None
    step1, step2 = lib.mj_step1, lib.mj_step2
    atan2 = math.atan2

    @njit(nogil=True)  # not cached: the ctypes addresses differ from one process to the next
    def stand(model, data, sd, ctrl, t, rec, i0, n, base, k, offsets, a, ts, cos_fall, low_z, idx):  # type: ignore[no-untyped-def]
        """Steps i0..n-1 of ``rec`` (``BipedSim._advance``'s standing branch, line for line);
        returns (steps done up to, a_left, a_right, 0 | FELL | BLOWN)."""
        izx, izz, iwy, icom, itL, itR = idx[0], idx[1], idx[2], idx[3], idx[4], idx[5]
        k00, k01, k02, k03, k10, k11, k12, k13 = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7]
        dL, dR = offsets[0], offsets[1]
        aL, aR = a[0], a[1]
        ns = sd.shape[0]
        for i in range(i0, n):
            s = base + i
            step1(model, data)
            th = atan2(sd[izx], sd[izz])
            thd = sd[iwy]
            uL = dL - (k00 * th + k01 * thd + k02 * aL + k03 * aR)
            uR = dR - (k10 * th + k11 * thd + k12 * aL + k13 * aR)
            if uL - uL == 0.0 and uR - uR == 0.0:
                ctrl[0] = uL
                ctrl[1] = uR
            else:
                ctrl[0] = 0.0
                ctrl[1] = 0.0
                aL = math.nan
            step2(model, data)
            for j in range(ns):
                rec[i, j] = sd[j]
            rec[i, ns] = aL
            rec[i, ns + 1] = aR
            rec[i, ns + 2] = 0.0
            aL += ts * sd[itL]
            aR += ts * sd[itR]
            blown = t[0] < s * ts
            if blown or sd[izz] < cos_fall or sd[icom] < low_z or not (aL - aL == 0.0 and aR - aR == 0.0):
                return i + 1, aL, aR, BLOWN if blown else FELL
        return n, aL, aR, 0

    return stand


@functools.cache
def kernel() -> Callable[..., tuple[int, float, float, int]] | None:
    """``stand``, compiled on its first call in each process (``server.labworker`` makes that
    call at start, before any student waits on it)."""
    return _compile()
