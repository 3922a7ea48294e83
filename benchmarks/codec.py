"""µs per encode and per decode with E2E: the trike codec's fast path (generated from the
DBC's signal definitions), its cantools reference path (``fast=False``) and plain
cantools, side by side in one run (thread CPU time, best of 5); and the SecOC cost of a
BrakeCmd: AES-128-CMAC sign (RCU) and verify (brake unit), on the byte-aligned path and
through cantools' ``apply_authenticator`` / ``verify_authenticator``.

    .venv/bin/python benchmarks/codec.py [--n 20000]
"""
from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dbc.codec import E2E_SIGNALS, FrameDecoder, FrameEncoder, load_contract  # noqa: E402

VALUES = {"YawRate": 0.1234, "AccelLat": -3.2, "AccelLong": 0.5, "ImuStatus": 0}


def per_call_us(fn, n: int) -> float:
    best = math.inf
    for _ in range(5):  # best of 5 repeats: the least disturbed by the shared machine
        t = time.thread_time_ns()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time_ns() - t) / n / 1e3)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    c = load_contract()
    m = c["Imu"].cantools_message
    msg = FrameEncoder(c).encode("Imu", VALUES)
    data = bytes(msg.data)
    plain = dict(VALUES, CRC=0, Counter=0)
    rows = [
        ("cantools encode (strict)", per_call_us(lambda: m.encode(plain), n)),
        ("cantools encode (strict=False)", per_call_us(lambda: m.encode(plain, strict=False), n)),
        ("cantools decode_message", per_call_us(lambda: c.db.decode_message(0x110, data), n)),
        ("cantools decode (no choices)", per_call_us(lambda: m.decode(data, decode_choices=False), n)),
    ]
    for fast in (True, False):
        path = "fast" if fast else "cantools"
        enc, dec = FrameEncoder(c, fast=fast), FrameDecoder(c, fast=fast)
        rows.append((f"trike encode, {path} (+clip, counter, CRC)", per_call_us(lambda: enc.encode("Imu", VALUES), n)))
        # decode with E2E: a fresh counter each call so every frame is 'OK', not 'repeated'
        frames = [enc.encode("Imu", VALUES) for _ in range(16)]
        i = [0]

        def trike_decode():
            i[0] = (i[0] + 1) & 15
            return dec.decode(frames[i[0]])
        rows.append((f"trike decode, {path} (+DLC, CRC, counter, range)", per_call_us(trike_decode, n)))
    print(f"codec benchmark, Imu, {n} calls x best of 5, thread CPU time, "
          f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    for name, us in rows:
        print(f"  {name:<50} {us:7.2f} µs")
    # every message of the DBC, fast against the reference path
    print("\nper message, decode / encode µs (fast vs cantools reference path):")
    fast_enc, ref_enc = FrameEncoder(c), FrameEncoder(c, fast=False)
    fast_dec, ref_dec = FrameDecoder(c, max_counter_jump=16), FrameDecoder(c, max_counter_jump=16, fast=False)
    for name, spec in c.by_name.items():
        vals = {s: (lo + hi) / 3 if math.isfinite(lo + hi) else 0.0 for s, lo, hi in spec.ranges}
        frames = [fast_enc.encode(name, vals) for _ in range(16)]
        k = [0]

        def dec_with(d):
            k[0] = (k[0] + 1) & 15
            return d.decode(frames[k[0]])
        nn = max(n // 4, 1000)
        cols = [per_call_us(lambda: dec_with(fast_dec), nn), per_call_us(lambda: dec_with(ref_dec), nn),
                per_call_us(lambda: fast_enc.encode(name, vals), nn), per_call_us(lambda: ref_enc.encode(name, vals), nn)]
        sigs = len([s for s in spec.cantools_message.signals if s.name not in E2E_SIGNALS])
        print(f"  {name:<14}{sigs:>2} signals   decode {cols[0]:6.2f} / {cols[1]:6.2f}   "
              f"encode {cols[2]:6.2f} / {cols[3]:6.2f}")
    secoc_cost(c, n)


def secoc_cost(c, n: int) -> None:
    """SecOC per BrakeCmd: sign = freshness + CMAC + trailer; verify = freshness
    reconstruction + CMAC + compare (the brake unit's whole check). A throwaway key."""
    from dbc.secoc import CommandSigner, CommandVerifier, Key, SecuredMessage, freshness_value

    key = Key.generate()
    cmac = key.cmac()
    sm = SecuredMessage.of(c, "BrakeCmd")
    payload = FrameEncoder(c).encode("BrakeCmd", {"PressureDemandLeft": 42.0, "SyncEcho": 7}).data
    unit, rcu = CommandVerifier(key, c), CommandSigner(key, c)
    rcu.on_sync(bytes(unit.new_epoch()))
    frames = []
    for _ in range(250):
        frames.append(bytes(rcu.sign(payload)))
    j = [0]

    def sign():
        rcu.msg = 0            # stay inside the epoch's 256 counts
        return rcu.sign(payload)

    def verify():
        j[0] = (j[0] + 1) % 250
        if j[0] == 0:
            unit._last.clear()
        return unit.verify(frames[j[0]])
    fv = freshness_value(1, 0, 5)
    ref = bytes(sm.apply_reference(cmac, payload, fv))
    rows = [("AES-128-CMAC of 12 bytes (cryptography)", per_call_us(lambda: cmac.mac(bytes(12)), n)),
            ("sign BrakeCmd (RCU: CommandSigner.sign)", per_call_us(sign, n)),
            ("verify BrakeCmd (brake unit: CommandVerifier.verify)", per_call_us(verify, n)),
            ("sign, cantools apply_authenticator", per_call_us(lambda: sm.apply_reference(cmac, payload, fv), n // 4)),
            ("verify, cantools verify_authenticator",
             per_call_us(lambda: __import__("cantools").autosar.verify_authenticator(ref, sm.dbmsg, cmac.authenticator_fn,
                                                                                     fv), n // 4))]
    print("\nSecOC (profile 1, 24Bit-CMAC-8Bit-FV) per BrakeCmd:")
    for name, us in rows:
        print(f"  {name:<50} {us:7.2f} µs")


if __name__ == "__main__":
    main()
