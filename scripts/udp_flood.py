#!/usr/bin/env python3
"""A hostile UDP flood for the served plant's tests and benchmarks (loopback only).

Usage: ``python scripts/udp_flood.py HOST PORT COUNT SECONDS [KIND [RATE [SOURCES]]]``: builds the
datagrams of KIND, prints ``ready``, waits for a line on stdin, then sends up to COUNT datagrams for
at most SECONDS (at most RATE per second; 0 = as fast as it can) from SOURCES sockets (source
addresses) and prints what it sent (``COUNT SECONDS``).

KIND ``mix`` (default): foreign RESET / CLEAR / COMMAND / STATS packets of protocol version 3 (the
beam's layout), junk and unknown types; used by ``scripts/bench_server.py --attack`` and
``tests/hil/net/test_server_security.py``. KIND ``hello``: HELLOs with fresh nonces (no secret
needed), the handshake flood of ``scripts/bench_hello_flood.py``.
"""
import os, random, socket, struct, sys, time
host, port, count, seconds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
kind = sys.argv[5] if len(sys.argv) > 5 else "mix"
rate = float(sys.argv[6]) if len(sys.argv) > 6 else 0.0
sources = int(sys.argv[7]) if len(sys.argv) > 7 else 1
rnd = random.Random(1)
pk = []
if kind == "hello":  # HELLO: magic, version 3, type 9, 2 pad bytes, a 16-byte nonce, padded to 140 bytes
    pk = [struct.pack("<4sBB2x16s", b"HILB", 3, 9, os.urandom(16)).ljust(140, b"\x00") for _ in range(4096)]
else:
    for e in range(1, 9):
        pk += [struct.pack("<4sBBHII", b"HILB", 3, 3, 0, e, rnd.getrandbits(32)),               # RESET
               struct.pack("<4sBBHII", b"HILB", 3, 3, 1, 0, rnd.getrandbits(32)),               # CLEAR
               struct.pack("<4sBBHIIQ3d", b"HILB", 3, 2, 0, e, 0, rnd.randrange(4096), 1.5, 1.5, 1.5),
               struct.pack("<4sBBHII", b"HILB", 3, 4, 0, 0, e),                                 # STATS
               bytes(rnd.getrandbits(8) for _ in range(rnd.choice([3, 16, 48, 96, 300]))),      # junk
               b"HILB\x03\x6e" + bytes(42)]                                                   # unknown type
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(max(1, sources))]
print("ready", flush=True)
sys.stdin.readline()  # go
addr, n, sent, t0 = (host, port), len(pk), 0, time.perf_counter()
ns = len(socks)
while sent < count:
    try:
        socks[sent % ns].sendto(pk[sent % n], addr)
    except OSError:
        pass
    sent += 1
    if rate and not sent % 64:
        ahead = sent / rate - (time.perf_counter() - t0)
        if ahead > 0:
            time.sleep(ahead)
    if not sent & 1023 and time.perf_counter() - t0 > seconds:
        break
print(sent, time.perf_counter() - t0)
