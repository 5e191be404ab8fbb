#!/usr/bin/env python3
"""Subscribe to a cosim run with the eclipse-zenoh Python package (not our code) and decode
the measurements' postcard envelopes by hand.

    pip install eclipse-zenoh==1.10.2
    python3 scripts/subscribe.py --connect tcp/127.0.0.1:7447 --key 'cosim/<run-id>/**'

Prints one JSON object at the end: message counts per key and the last measurement.
Postcard layout of Envelope<Measurement> (see protocol/src/wire.rs): wire_version u16
varint, run_id (varint length + UTF-8), seq u64 varint, step u64 varint, t f64 (8 bytes LE),
wall_ns u64 varint, sender u64 varint (wire version 5; the header is that of version 4), then the body: x, y, psi, u_r, v_r, r as f64 (8 bytes LE each), then a
CRC-32 of all those bytes (4 bytes LE).
"""
import argparse
import json
import struct
import threading
import time

import zenoh


def varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def envelope(buf):
    i = 0
    version, i = varint(buf, i)
    n, i = varint(buf, i)
    run_id = buf[i:i + n].decode()
    i += n
    seq, i = varint(buf, i)
    step, i = varint(buf, i)
    (t,) = struct.unpack_from("<d", buf, i)
    i += 8
    wall_ns, i = varint(buf, i)
    sender, i = varint(buf, i)
    return {"version": version, "run_id": run_id, "seq": seq, "step": step, "t": t, "sender": sender}, i


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--key", required=True)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--until-end", action="store_true", help="stop after the plant's end of run")
    ap.add_argument("--garbage-to", help="after the first measurement, put malformed payloads on this key")
    ap.add_argument("--garbage-count", type=int, default=3)
    a = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(a.listen or ["tcp/127.0.0.1:0"]))
    if a.connect:
        conf.insert_json5("connect/endpoints", json.dumps(a.connect))

    counts = {}
    last = {}
    first_measurement = threading.Event()
    ended = threading.Event()
    lock = threading.Lock()

    def on_sample(sample):
        key = str(sample.key_expr)
        buf = bytes(sample.payload.to_bytes())
        with lock:
            counts[key] = counts.get(key, 0) + 1
            if key.endswith("/plant/measurement"):
                head, i = envelope(buf)
                x, y, psi, u_r, v_r, r = struct.unpack_from("<6d", buf, i)
                last.update(head, x=x, y=y, psi=psi, u_r=u_r, v_r=v_r, r=r)
                first_measurement.set()
            elif key.endswith("/plant/end"):
                ended.set()

    session = zenoh.open(conf)
    sub = session.declare_subscriber(a.key, on_sample)
    deadline = time.time() + a.seconds
    if a.garbage_to and first_measurement.wait(a.seconds):
        for i in range(a.garbage_count):
            # Not a postcard envelope: too short, wrong version, trailing bytes.
            session.put(a.garbage_to, bytes([0xFF, 0xFF, 0x7F, i]) * (i + 1))
    while time.time() < deadline:
        if a.until_end and ended.wait(0.1):
            time.sleep(0.5)  # late guidance/command of the last step
            break
        if not a.until_end:
            time.sleep(0.1)
    sub.undeclare()
    session.close()
    with lock:
        print(json.dumps({"counts": counts, "last_measurement": last}))


if __name__ == "__main__":
    main()
