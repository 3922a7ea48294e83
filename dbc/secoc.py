"""SecOC for ``BrakeCmd``: AUTOSAR profile 1 ("24Bit-CMAC-8Bit-FV") and its freshness sync.

What it protects against: E2E's CRC is computable by any node that knows the DBC, so a
third node could command the brakes (the fault campaign's spoof rolled the trike over).
A MAC under a secret key is not computable without the key; the freshness value makes a
recorded authentic frame worthless later.

Authenticator (both secured messages, via cantools' ``apply_authenticator`` /
``verify_authenticator``, with the SecOC properties read from the DBC attributes
``SecOC*`` -- cantools takes them from ARXML only, so they are attached to the DBC's
message objects here)::

    MAC = AES-128-CMAC(key, DataID (16 bit) || payload || full freshness value)
    on the wire: payload || freshness LSBs || 24 most significant bits of the MAC

Freshness value of ``BrakeCmd`` (48 bits, opendbc's Toyota layout without the flag bits)::

    TripCounter (16)  ||  ResetCounter (24)  ||  MessageCounter (8)
    ------ from the brake unit's SecOcSync ------   RCU, per frame    -> 8 LSBs on the wire

The brake unit is the freshness master (as the vehicle is for opendbc's
``SECOC_SYNCHRONIZATION``): it owns the trip counter (+1 per power-up, kept in NVM on a
real unit; a run parameter here) and starts a new epoch (ResetCounter + 1) with every
``SecOcSync`` it sends (100 ms). The RCU signs with the epoch of the newest authentic
sync and a message counter that restarts at 0 in every epoch; it never moves back to
an older epoch (freshness rollback) and stops signing when an epoch's 256 counter values
are used up (no sync for 2.56 s at 100 Hz): its commands then stop and the brake unit
releases on its timeout.

The brake unit rebuilds the full value from its epoch and the 8 bits received: it
accepts a message counter newer than the last accepted one in the current epoch by at
most ``window``, or -- until the first frame of the current epoch arrives -- the same in
the previous epoch (a sync the RCU has not seen yet). Anything else is a freshness
failure; a fresh value whose MAC does not verify is a MAC failure. A replay repeats
an old counter (freshness) or, rebuilt into the current epoch or trip, no longer has
the MAC of that value (mac).

Keys: 16 random bytes as 32 hex digits in a file of their own (``trike keygen``), never in
the repository except the test key under ``tests/``, never in a log, report, repr or
exception (:class:`Key` hides it).
"""
from __future__ import annotations

import enum
import os
import secrets
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cantools.autosar import apply_authenticator, verify_authenticator
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from .codec import Contract

KEY_BYTES = 16                    # AES-128
KEY_ENV = "TRIKE_SECOC_KEY"       # path of the key file, when no --key / TOML key_file is given
SECURED = "BrakeCmd"
SYNC = "SecOcSync"
MSG_COUNTER_BITS = 8
RESET_BITS = 24
TRIP_BITS = 16
AUTH_ALGORITHM = "CMAC-AES-128"


class SecOcKeyError(ValueError):
    """A key that cannot be used; the message names the file and the reason, never the key."""


class Key:
    """A 128-bit SecOC key. ``repr``/``str`` never show it; it compares by value."""

    __slots__ = ("_material",)

    def __init__(self, material: bytes) -> None:
        if type(material) is not bytes or len(material) != KEY_BYTES:
            raise SecOcKeyError(f"a SecOC key is {KEY_BYTES} bytes")
        self._material = material

    @classmethod
    def generate(cls) -> "Key":
        return cls(secrets.token_bytes(KEY_BYTES))

    @classmethod
    def load(cls, path: str | Path) -> "Key":
        """Read a key file: 32 hex digits (whitespace around them ignored)."""
        p = Path(path)
        try:
            text = p.read_bytes()
        except FileNotFoundError:
            raise SecOcKeyError(f"SecOC key file {p}: not found (create one with: trike keygen {p})") from None
        except IsADirectoryError:
            raise SecOcKeyError(f"SecOC key file {p}: is a directory") from None
        except OSError as exc:
            raise SecOcKeyError(f"SecOC key file {p}: cannot be read ({exc.strerror or type(exc).__name__})") from None
        try:
            material = bytes.fromhex(text.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            material = b""
        if len(material) != KEY_BYTES:
            raise SecOcKeyError(f"SecOC key file {p}: not a {8 * KEY_BYTES}-bit key "
                                f"({2 * KEY_BYTES} hex digits, as trike keygen writes)") from None
        return cls(material)

    def __repr__(self) -> str:
        return "Key(<hidden>)"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Key) and secrets.compare_digest(self._material, other._material)

    def __hash__(self) -> int:
        return hash((Key, self._material))

    def cmac(self) -> "Cmac":
        return Cmac(self._material)


def write_new_key(path: str | Path) -> Path:
    """Write a fresh random key to ``path`` (mode 0600); never overwrites a file."""
    p = Path(path)
    if p.exists() or p.is_symlink():
        raise SecOcKeyError(f"{p}: already exists; refusing to overwrite a key (remove it first)")
    if not p.parent.is_dir():
        raise SecOcKeyError(f"{p}: directory {p.parent} does not exist")
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SecOcKeyError(f"{p}: already exists; refusing to overwrite a key (remove it first)") from None
    except OSError as exc:
        raise SecOcKeyError(f"{p}: cannot create ({exc.strerror or type(exc).__name__})") from None
    try:
        os.fchmod(fd, 0o600)   # whatever the umask
        os.write(fd, (secrets.token_bytes(KEY_BYTES).hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return p


def key_file_from_toml(toml_path: str | Path | None) -> Path | None:
    """``[secoc] key_file`` of a node's TOML (relative to the TOML's directory), or None."""
    if toml_path is None:
        return None
    p = Path(toml_path)
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return None   # the node's own loader reports a bad TOML
    kf = data.get("secoc", {}).get("key_file", "") if isinstance(data.get("secoc"), dict) else ""
    if not isinstance(kf, str) or not kf:
        return None
    q = Path(kf).expanduser()
    return q if q.is_absolute() else p.parent / q


def resolve_key(explicit: str | Path | None = None, toml_path: str | Path | None = None) -> Key | None:
    """The key a node uses: ``--key PATH``, else its TOML's ``[secoc] key_file``, else
    ``$TRIKE_SECOC_KEY``; None when none is given. A given but unusable key raises
    :class:`SecOcKeyError`."""
    path = explicit if explicit not in (None, "") else key_file_from_toml(toml_path)
    if path in (None, ""):
        path = os.environ.get(KEY_ENV) or None
    return Key.load(path) if path is not None else None


class Cmac:
    """AES-128-CMAC under one key (``cryptography``); the key schedule is done once and
    copied per message."""

    __slots__ = ("_base",)

    def __init__(self, material: bytes) -> None:
        self._base = CMAC(algorithms.AES128(material))

    def __repr__(self) -> str:
        return "Cmac(<key hidden>)"

    def mac(self, data: bytes) -> bytes:
        c = self._base.copy()
        c.update(data)
        return c.finalize()

    def authenticator_fn(self, _dbmsg, auth_data: bytes, _freshness: int) -> bytes:
        """cantools' ``SecOCAuthenticatorFn``: the full MAC (cantools keeps its MSBs)."""
        return self.mac(auth_data)


@dataclass(frozen=True)
class SecuredMessage:
    """One secured message: its cantools message with the SecOC properties attached."""

    name: str
    frame_id: int
    data_id: int
    payload_length: int
    freshness_bits: int
    freshness_tx_bits: int
    auth_tx_bits: int
    dbmsg: object

    @classmethod
    def of(cls, contract: Contract, name: str) -> "SecuredMessage":
        spec = contract[name]
        m = spec.cantools_message
        attrs = m.dbc.attributes if m.dbc is not None else {}

        def attr(key: str) -> int:
            if key not in attrs:
                raise ValueError(f"message {name}: DBC attribute {key} missing (SecOC properties)")
            return int(attrs[key].value)

        props = AutosarSecOCProperties(auth_algorithm_name=AUTH_ALGORITHM, freshness_algorithm_name="trike-trip-reset",
                                       payload_length=attr("SecOCPayloadLength"), data_id=attr("SecOCDataId"),
                                       auth_tx_bit_length=attr("SecOCAuthTxBits"),
                                       freshness_bit_length=attr("SecOCFreshnessBits"),
                                       freshness_tx_bit_length=attr("SecOCFreshnessTxBits"))
        total = 8 * props.payload_length + props.freshness_tx_bit_length + props.auth_tx_bit_length
        if total != 8 * spec.length:
            raise ValueError(f"message {name}: SecOC layout is {total} bits, the frame {8 * spec.length}")
        if m.autosar is None:
            m.autosar = AutosarMessageSpecifics()
        m.autosar._secoc = props
        out = cls(name, spec.frame_id, props.data_id, props.payload_length, props.freshness_bit_length,
                  props.freshness_tx_bit_length, props.auth_tx_bit_length, m)
        out.self_check()
        return out

    def apply(self, cmac: Cmac, payload: bytes | bytearray, fv: int) -> bytearray:
        """The frame: payload, freshness LSBs, truncated MAC. Byte-aligned layouts (both of
        trike.dbc's) take :meth:`_apply_aligned`, checked against cantools when built."""
        if self._aligned:
            return self._apply_aligned(cmac, payload, fv)
        return self.apply_reference(cmac, payload, fv)

    def apply_reference(self, cmac: Cmac, payload: bytes | bytearray, fv: int) -> bytearray:
        """cantools' ``apply_authenticator`` (bitstruct formats compiled per call: ~50 us)."""
        return apply_authenticator(bytes(payload), self.dbmsg, cmac.authenticator_fn, fv)

    def verify(self, cmac: Cmac, data: bytes, fv: int) -> bool:
        """cantools' ``verify_authenticator`` semantics: the frame equals its re-application."""
        if self._aligned:
            return len(data) == 8 and self._apply_aligned(cmac, data, fv) == data
        return verify_authenticator(data, self.dbmsg, cmac.authenticator_fn, fv)

    @property
    def _aligned(self) -> bool:
        return self.freshness_bits % 8 == 0 and self.freshness_tx_bits % 8 == 0 and self.auth_tx_bits % 8 == 0

    def _apply_aligned(self, cmac: Cmac, payload: bytes | bytearray, fv: int) -> bytearray:
        """The same bytes as cantools for a byte-aligned layout: the auth data is
        DataID (2 bytes, big-endian) || payload || FV (big-endian), the trailer the FV's
        low bytes and the MAC's first bytes (bitstruct packs MSB first)."""
        n = self.payload_length
        head = bytes(payload[:n])
        mac = cmac.mac(self.data_id.to_bytes(2, "big") + head + fv.to_bytes(self.freshness_bits // 8, "big"))
        ntx = self.freshness_tx_bits // 8
        tx = (fv & ((1 << self.freshness_tx_bits) - 1)).to_bytes(ntx, "big") if ntx else b""
        return bytearray(head + tx + mac[:self.auth_tx_bits // 8])

    def self_check(self) -> None:
        """Never trust the aligned path blindly: it must reproduce cantools (throwaway key)."""
        if not self._aligned:
            return
        cmac = Key.generate().cmac()
        for i, payload in enumerate((bytes(8), b"\xff" * 8, bytes(range(1, 9)))):
            fv = (0x0123456789AB >> i) & ((1 << self.freshness_bits) - 1)
            if self._apply_aligned(cmac, payload, fv) != self.apply_reference(cmac, payload, fv):
                raise AssertionError(f"{self.name}: the aligned SecOC path disagrees with cantools")

    def tx_freshness(self, data: bytes) -> int:
        """The freshness bits on the wire (right after the payload)."""
        n, off = self.freshness_tx_bits, 8 * self.payload_length
        word = int.from_bytes(data, "big")
        return (word >> (8 * len(data) - off - n)) & ((1 << n) - 1)


def freshness_value(trip: int, reset: int, msg: int) -> int:
    """TripCounter (16) || ResetCounter (24) || MessageCounter (8)."""
    return (trip << (RESET_BITS + MSG_COUNTER_BITS)) | (reset << MSG_COUNTER_BITS) | msg


class Verdict(str, enum.Enum):
    OK = "ok"
    MAC = "mac"                # fresh value, but the MAC does not verify (forged, wrong key, replayed)
    FRESHNESS = "freshness"    # not newer than the last accepted within the window (replay, rollback)
    NO_KEY = "no_key"          # this node has no key: nothing can be verified, nothing is applied
    REPEAT = "repeat"          # (sync only) the epoch already in use


_COUNTER_SPAN = 1 << MSG_COUNTER_BITS


class CommandSigner:
    """The RCU's side: follows the brake unit's authentic ``SecOcSync`` and signs ``BrakeCmd``."""

    def __init__(self, key: Key, contract: Contract) -> None:
        self._cmac = key.cmac()
        self._cmd = SecuredMessage.of(contract, SECURED)
        self._sync = SecuredMessage.of(contract, SYNC)
        self.epoch: tuple[int, int] | None = None     # (trip, reset) of the newest authentic sync
        self.msg = 0

    @property
    def synced(self) -> bool:
        return self.epoch is not None

    def on_sync(self, data: bytes) -> Verdict:
        """Adopt an authentic sync newer than the epoch in use; an older one is refused."""
        got = verify_sync(self._sync, self._cmac, data)
        if got is None:
            return Verdict.MAC
        if self.epoch is not None and got <= self.epoch:
            return Verdict.REPEAT if got == self.epoch else Verdict.FRESHNESS
        self.epoch, self.msg = got, 0
        return Verdict.OK

    def sign(self, payload: bytes | bytearray) -> bytearray | None:
        """The frame with freshness and MAC, or None (no epoch yet, or its counter used up)."""
        if self.epoch is None or self.msg >= _COUNTER_SPAN:
            return None
        fv = freshness_value(self.epoch[0], self.epoch[1], self.msg)
        self.msg += 1
        return self._cmd.apply(self._cmac, payload[:self._cmd.payload_length] + bytes(4), fv)


def verify_sync(sync: SecuredMessage, cmac: Cmac, data: bytes) -> tuple[int, int] | None:
    """(trip, reset) of an authentic ``SecOcSync``, else None. The ResetCounter is the
    sync's own freshness value, sent in full; the trip counter is its payload."""
    if len(data) != 8:
        return None
    trip = int.from_bytes(data[:2], "little")
    reset = sync.tx_freshness(data)
    return (trip, reset) if sync.verify(cmac, data, reset) else None


def make_sync(sync: SecuredMessage, cmac: Cmac, trip: int, reset: int) -> bytearray:
    return sync.apply(cmac, trip.to_bytes(2, "little") + bytes(6), reset)


class CommandVerifier:
    """The brake unit's side: the freshness master and the verifier of ``BrakeCmd``.

    ``window`` is the acceptance window in message counts (newer by 1..window than the
    last accepted). ``key`` None: every frame is ``NO_KEY`` and no sync can be made.
    ``follow=True`` makes a verifier that takes its epochs from the authentic syncs it
    sees instead of making them (the campaign's oracle and ``trike analyze``)."""

    def __init__(self, key: Key | None, contract: Contract, trip: int = 1, window: int = 16) -> None:
        if not 1 <= window < _COUNTER_SPAN:
            raise ValueError(f"SecOC window {window}: must be 1..{_COUNTER_SPAN - 1} messages")
        if not 0 <= trip < (1 << TRIP_BITS):
            raise ValueError(f"SecOC trip counter {trip}: must be 0..{(1 << TRIP_BITS) - 1}")
        self._cmac = key.cmac() if key is not None else None
        self._cmd = SecuredMessage.of(contract, SECURED)
        self._sync = SecuredMessage.of(contract, SYNC)
        self.window = window
        self.trip = trip
        self.reset = -1                      # no epoch yet: nothing is fresh
        self._last: dict[int, int] = {}      # reset -> last accepted message counter
        self._prev_open = False              # previous epoch still accepted (no frame of the current yet)

    @property
    def has_key(self) -> bool:
        return self._cmac is not None

    def new_epoch(self) -> bytearray | None:
        """Start the next epoch; the ``SecOcSync`` payload that announces it (None without key)."""
        if self._cmac is None:
            return None
        self.reset = (self.reset + 1) % (1 << RESET_BITS)
        self._enter(self.reset)
        return make_sync(self._sync, self._cmac, self.trip, self.reset)

    def rekey(self, key: "Key | Cmac | None") -> "Cmac | None":
        """Verify (and sign syncs) with another key from now on (fault injection: a unit
        with the wrong key); returns the one it replaces, to put it back."""
        old = self._cmac
        self._cmac = key.cmac() if isinstance(key, Key) else key
        return old

    def new_trip(self) -> None:
        """A power cycle: the next trip counter; every earlier frame is stale."""
        self.trip = (self.trip + 1) % (1 << TRIP_BITS)
        self.reset = -1
        self._last.clear()
        self._prev_open = False

    def follow(self, data: bytes) -> Verdict:
        """Take the epoch of an authentic sync (a following verifier)."""
        if self._cmac is None:
            return Verdict.NO_KEY
        got = verify_sync(self._sync, self._cmac, data)
        if got is None:
            return Verdict.MAC
        if (got[0], got[1]) <= (self.trip, self.reset):
            return Verdict.REPEAT if got == (self.trip, self.reset) else Verdict.FRESHNESS
        if got[0] != self.trip:
            self.trip, self._last = got[0], {}
        self.reset = got[1]
        self._enter(got[1])
        return Verdict.OK

    def _enter(self, reset: int) -> None:
        self._last = {r: m for r, m in self._last.items() if r == reset - 1}
        self._prev_open = True

    def verify(self, data: bytes) -> Verdict:
        """Authenticate one ``BrakeCmd`` payload; an accepted one advances the freshness."""
        if self._cmac is None:
            return Verdict.NO_KEY
        if self.reset < 0 or len(data) != 8:
            return Verdict.FRESHNESS
        m = self._cmd.tx_freshness(data)
        epochs = (self.reset, self.reset - 1) if self._prev_open else (self.reset,)
        fresh = False
        for r in epochs:
            last = self._last.get(r, -1)
            if r < 0 or not 0 < m - last <= self.window:
                continue
            fresh = True
            if self._cmd.verify(self._cmac, data, freshness_value(self.trip, r, m)):
                self._last[r] = m
                if r == self.reset:
                    self._prev_open = False
                return Verdict.OK
        return Verdict.MAC if fresh else Verdict.FRESHNESS


# ------------------------------------------------------------------ command line

KEY_HELP = ("SecOC key file (32 hex digits, as written by 'trike keygen PATH'); "
            f"default: the node TOML's [secoc] key_file, else ${KEY_ENV}")


def add_key_argument(parser) -> None:
    """``--key PATH`` as every command that runs the RCU or the brake unit spells it."""
    parser.add_argument("--key", default=None, metavar="PATH", help=KEY_HELP)


def node_key(explicit: str | Path | None, toml_path: str | Path | None = None, whose: str = "") -> Key:
    """The key a bus node must have; a clear :class:`SecOcKeyError` when there is none.

    ``whose`` says whose key it is when that is not the command itself (e.g. "for the
    plant and controller processes"): the CLI already puts the command's name in front
    of the line, so the message never names it again."""
    key = resolve_key(explicit, toml_path)
    if key is None:
        raise SecOcKeyError(f"no SecOC key{' ' + whose if whose else ''}: give --key PATH, [secoc] key_file in its "
                            f"TOML, or ${KEY_ENV} (create a key with: trike keygen PATH)")
    return key


def run_key(explicit: str | Path | None, toml_path: str | Path | None = None) -> tuple[Key, bool]:
    """The key of a single-process simulation, and whether it is a random one made for
    this run (no key given anywhere): the frames' MACs then differ from run to run."""
    key = resolve_key(explicit, toml_path)
    return (key, False) if key is not None else (Key.generate(), True)


RANDOM_KEY_NOTE = ("no SecOC key given (--key, ${env}): using a random key for this run; "
                   "the MAC bytes of its frames will differ in every run").replace("{env}", KEY_ENV)
