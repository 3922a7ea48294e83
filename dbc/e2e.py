"""AUTOSAR E2E Profile 2 protection, as implemented in ``cantools.autosar.end_to_end``.

Layout (every protected message of ``trike.dbc``)::

    byte 0         CRC-8H2F (poly 0x2F, init 0xFF, xor-out 0xFF) over bytes 1..7, then DataIDList[counter]
    byte 1 [3:0]   alive counter 0..15, +1 per frame, wraps 15 -> 0

The 16-entry Data ID list of each message is defined once, in the DBC attribute
``E2EDataIDList``. A different Data ID per message and per counter value means a
frame with a valid CRC for one message is rejected when it appears under another ID.

The CRC detects corruption, not forgery: any node that knows the DBC computes it.

The reference implementation is cantools' ``compute_profile2_crc``; it is bitwise
pure Python (≈ 13 µs per frame here). The hot path uses anycrc's table-driven C
implementation of the same CRC-8/AUTOSAR (≈ 0.9 µs); tests check the two agree
bit for bit, so the CRC is still not hand-written.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import anycrc

_CRC8_AUTOSAR = anycrc.Model("CRC8-AUTOSAR")
_crc8 = _CRC8_AUTOSAR.calc
crc8_autosar = _crc8    # THE CRC of Profile 2 (poly 0x2F, init 0xFF, xor-out 0xFF); every variant derives from it
_ONE_BYTE = {i: bytes((i,)) for i in range(256)}   # a Data ID as the byte appended to the CRC input

COUNTER_MODULO = 16


def profile2_crc(payload: bytes | bytearray, data_ids: tuple[int, ...]) -> int:
    """CRC-8H2F of ``payload[1:]`` followed by ``data_ids[counter]`` (Profile 2)."""
    data_id = data_ids[payload[1] & 0x0F]
    tail = _ONE_BYTE.get(data_id) if type(data_id) is int else None
    return _crc8(bytes(payload[1:]) + (tail if tail is not None else bytes((data_id,))))


def profile2_crc_reference(payload: bytes | bytearray, data_ids: tuple[int, ...]) -> int:
    """The same CRC through cantools' reference implementation (slow; for tests)."""
    from cantools.autosar.end_to_end import compute_profile2_crc
    crc = compute_profile2_crc(bytes(payload), data_ids[payload[1] & 0x0F])
    assert crc is not None  # payloads of >= 2 bytes always give a CRC
    return crc


def protect(payload: bytearray, counter: int, data_ids: tuple[int, ...]) -> bytearray:
    """Write ``counter`` into the low nibble of byte 1, then the CRC into byte 0."""
    payload[1] = (payload[1] & 0xF0) | (counter & 0x0F)
    payload[0] = profile2_crc(payload, data_ids)
    return payload


def crc_ok(payload: bytes | bytearray, data_ids: tuple[int, ...]) -> bool:
    return len(payload) >= 2 and payload[0] == profile2_crc(payload, data_ids)


class Profile2:
    """:func:`profile2_crc`, :func:`crc_ok` and :func:`protect` for one Data ID list, with
    the appended Data ID bytes prepared once (the codec's per-frame path)."""

    __slots__ = ("data_ids", "_tails")

    def __init__(self, data_ids: tuple[int, ...]) -> None:
        self.data_ids = data_ids
        self._tails = tuple(bytes((d,)) for d in data_ids)   # ValueError for an ID beyond a byte

    def crc(self, payload: bytes | bytearray) -> int:
        return _crc8(bytes(payload[1:]) + self._tails[payload[1] & 0x0F])

    def ok(self, payload: bytes | bytearray) -> bool:
        return len(payload) >= 2 and payload[0] == _crc8(bytes(payload[1:]) + self._tails[payload[1] & 0x0F])

    def protect(self, payload: bytearray, counter: int) -> bytearray:
        c = counter & 0x0F
        payload[1] = (payload[1] & 0xF0) | c
        payload[0] = _crc8(bytes(payload[1:]) + self._tails[c])
        return payload


def counter_delta(previous, current):
    """Forward distance of the alive counter, 0..15 (0 = repeated, 1 = next).
    Works on ints and, element-wise, on numpy arrays."""
    return (current - previous) % COUNTER_MODULO


def frames_lost(delta, rejected_between=0):
    """THE counter rule: frames lost before an accepted frame whose counter moved by
    ``delta`` (:func:`counter_delta`) since the last accepted one, when
    ``rejected_between`` frames of the message were received and rejected in between
    (each used one counter value, so a corrupted frame is an error, not also a loss).
    A receiver that does not count its rejects passes 0. ``delta == 0`` is a repeat."""
    return delta - 1 - rejected_between


class E2EState(enum.Enum):
    """Receiver state of one message (after AUTOSAR's E2E state machine)."""

    NODATA = "nodata"    # nothing received yet
    INIT = "init"        # good frames seen, fewer than n_valid in a row
    VALID = "valid"
    INVALID = "invalid"  # too many errors; needs n_valid good frames in a row again
    TIMEOUT = "timeout"  # no good frame for timeout_cycles cycle times


@dataclass
class E2EReceiver:
    """Validity of one received message over time.

    A message becomes VALID after ``n_valid`` consecutive good frames. Each bad frame
    adds 1 to an error tally and each good frame removes 1 (openpilot's counter_fail);
    the message becomes INVALID when the tally reaches ``m_invalid``, and TIMEOUT when
    no good frame has arrived for ``timeout_cycles`` cycle times. From INVALID or
    TIMEOUT it needs ``n_valid`` good frames in a row again.

    Defaults: n_valid = 3, m_invalid = 3, timeout_cycles = 3 (at a 10 ms cycle a
    silent sender is declared lost 30 ms after its last good frame).
    """

    cycle_time: float
    n_valid: int = 3
    m_invalid: int = 3
    timeout_cycles: float = 3.0
    state: E2EState = E2EState.NODATA
    good_run: int = 0
    error_tally: int = 0
    last_good: float | None = None
    errors: int = field(default=0)

    def __post_init__(self) -> None:
        if self.cycle_time <= 0:
            raise ValueError(f"E2EReceiver: cycle_time must be > 0 s, got {self.cycle_time}")
        if self.n_valid < 1 or self.m_invalid < 1 or self.timeout_cycles <= 0:
            raise ValueError("E2EReceiver: n_valid, m_invalid >= 1 and timeout_cycles > 0 required")

    def on_frame(self, good: "bool | object", now: float) -> E2EState:
        """Account for one received frame: ``good`` is a bool or a ``DecodedFrame``
        (good when its status is OK)."""
        if good is not True and good is not False:   # not a bool
            good = bool(getattr(good, "ok"))
        if good:
            self.last_good = now
            self.good_run += 1
            tally = self.error_tally - 1
            self.error_tally = tally if tally > 0 else 0     # max(0, tally)
            if self.state is _VALID or self.good_run >= self.n_valid:
                self.state = _VALID
            else:
                self.state = _INIT
        else:
            self.errors += 1
            self.good_run = 0
            self.error_tally += 1
            if self.error_tally >= self.m_invalid:
                self.state = _INVALID
        return self.state

    def check(self, now: float) -> E2EState:
        """Apply the timeout at time ``now`` and return the state."""
        last_good = self.last_good
        if last_good is not None and self.state is not _NODATA:
            if now - last_good > self.timeout_cycles * self.cycle_time + 1e-9:
                self.state = _TIMEOUT
                self.good_run = 0
        return self.state

    @property
    def valid(self) -> bool:
        return self.state is _VALID


# the members as module constants: an attribute lookup on an Enum class is slow
_NODATA, _INIT, _VALID, _INVALID, _TIMEOUT = (E2EState.NODATA, E2EState.INIT, E2EState.VALID, E2EState.INVALID,
                                              E2EState.TIMEOUT)
