"""The contract between the nodes: the DBC, its E2E-protected frame codec, and the
bus and clock layers every node (plant, brake unit, RCU, tools) is built on.

- ``trike.dbc``        the wire contract (cantools-readable)
- :mod:`dbc.e2e`      AUTOSAR E2E Profile 2 protection and the receiver state machine
- :mod:`dbc.codec`    ``FrameEncoder.encode`` / ``FrameDecoder.decode`` with an exact status
- :mod:`dbc.bus`      opening a python-can ``Bus`` from options or python-can's config
- :mod:`dbc.clock`    ``WallClock`` / ``SimClock`` and a fixed-rate scheduler
"""
from pathlib import Path

DBC_PATH = Path(__file__).with_name("trike.dbc")

#: SocketCAN's CAN_ERR_FLAG: the bit that marks an error frame in a 32-bit can_id (and in
#: the 8-digit IDs of ``candump -L``); the low 29 bits then carry the error classes
CAN_ERR_FLAG = 0x20000000

from .mf4_support import defer as _defer_mf4  # noqa: E402

_defer_mf4()   # python-can would import asammdf + pandas on 'import can'; MF4 loads it when used
