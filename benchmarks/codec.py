"""µs per encode and per decode with E2E (trike codec) against plain cantools, side by side.

    .venv/bin/python benchmarks/codec.py [--n 20000]
"""
from __future__ import annotations

import argparse
import platform
import time

from dbc.codec import FrameDecoder, FrameEncoder, load_contract

VALUES = {"YawRate": 0.1234, "AccelLat": -3.2, "AccelLong": 0.5, "ImuStatus": 0}


def per_call_us(fn, n: int) -> float:
    best = float("inf")
    for _ in range(5):  # best of 5 repeats: the least disturbed by the shared machine
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    c = load_contract()
    m = c["Imu"].cantools_message
    enc, dec = FrameEncoder(c), FrameDecoder(c)
    msg = enc.encode("Imu", VALUES)
    data = bytes(msg.data)
    plain = dict(VALUES, CRC=0, Counter=0)
    rows = [
        ("cantools encode (strict)", per_call_us(lambda: m.encode(plain), n)),
        ("cantools encode (strict=False)", per_call_us(lambda: m.encode(plain, strict=False), n)),
        ("trike encode (+clip, counter, CRC)", per_call_us(lambda: enc.encode("Imu", VALUES), n)),
        ("cantools decode_message", per_call_us(lambda: c.db.decode_message(0x110, data), n)),
        ("cantools decode (no choices)", per_call_us(lambda: m.decode(data, decode_choices=False), n)),
    ]
    # decode with E2E: a fresh counter each call so every frame is 'OK', not 'repeated'
    frames = [enc.encode("Imu", VALUES) for _ in range(16)]
    i = [0]

    def trike_decode():
        i[0] = (i[0] + 1) & 15
        return dec.decode(frames[i[0]])
    rows.append(("trike decode (+DLC, CRC, counter, range)", per_call_us(trike_decode, n)))
    print(f"codec benchmark, {n} calls x best of 5, {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}")
    for name, us in rows:
        print(f"  {name:<42} {us:7.2f} µs")


if __name__ == "__main__":
    main()
