"""MF4 (ASAM MDF 4) through python-can and asammdf, the optional ``mf4`` extra
(``pip install 'trike[mf4]'``), loaded only when an MF4 file is read or written.

Why: python-can imports asammdf -- and with it pandas, +0.7 s CPU here -- on ``import can``
whenever asammdf is installed, which would tax every trike process (commands, nodes, the
children of ``hil`` and ``timing``). :func:`defer` runs when :mod:`dbc` is imported; the
packages ``firmware_py``, ``plant_sim`` and ``tools`` import :mod:`dbc` first, so in a trike
process python-can's first import sees asammdf as absent; :func:`mf4_module` undoes it and reloads
python-can's MF4 module the first time MF4 is needed, re-registering its reader and
writer, so ``can.LogReader``/``can.Logger`` on ``.mf4`` work as usual afterwards.
"""
from __future__ import annotations

import importlib
import sys

_DEFERRED = "asammdf"


def defer() -> None:
    """Hide asammdf from python-can's import-time probe (only if python-can is not loaded yet)."""
    if "can" not in sys.modules and _DEFERRED not in sys.modules:
        sys.modules[_DEFERRED] = None     # type: ignore[assignment]  # 'import asammdf' -> ImportError


def mf4_module():
    """python-can's ``can.io.mf4`` with asammdf loaded; ValueError naming the extra when
    asammdf is not installed."""
    import can.io.logger
    import can.io.mf4
    import can.io.player
    if sys.modules.get(_DEFERRED, False) is None:
        del sys.modules[_DEFERRED]
        importlib.reload(can.io.mf4)
        can.io.player.MESSAGE_READERS[".mf4"] = can.io.mf4.MF4Reader
        can.io.logger.MESSAGE_WRITERS[".mf4"] = can.io.mf4.MF4Writer
    try:
        import asammdf  # noqa: F401
    except ImportError:
        raise ValueError("MF4 needs asammdf: pip install 'trike[mf4]'") from None
    return can.io.mf4
