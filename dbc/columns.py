"""Frames as columns: the layout the batch decoder (:mod:`dbc.batch`) and the log tools
(:mod:`tools.logs.frames`) share.

One row per frame: ``ts_ns`` int64 ns, ``can_id`` uint32 (29 bits; for an error frame
its class bits), ``dlc`` uint8 data length in bytes, ``data`` uint8 [n, W] zero-padded
(W = 8, or 64 when a CAN FD frame is longer than 8 bytes), ``flags`` uint8 (below).
"""
FLAG_EXT = 0x01    # 29-bit identifier
FLAG_RTR = 0x02    # remote frame
FLAG_ERR = 0x04    # error frame
FLAG_FD = 0x08     # CAN FD frame
FLAG_BRS = 0x10    # CAN FD bit-rate switch
FLAG_ESI = 0x20    # CAN FD error state indicator
FLAG_TX = 0x40     # python-can ' T' suffix (sent by the logging node)

DATA_WIDTH = 8      # data columns of a chunk of classic frames
FD_DATA_WIDTH = 64  # data columns of a chunk that holds a CAN FD frame longer than 8 bytes
