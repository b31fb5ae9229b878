"""Plain zenoh, no rig code: samples over 3 kB into a slow consumer, shared memory on and off.

    .venv/bin/python bench/bench_zenoh_shm.py [--n 20000] [--size 4200] [--delay-ms 1.0]

Why it is here: ``rig replay --max`` into ``rig record`` lost runs of ~500 consecutive
blocks on the probe channels only (their blocks are 4.2 kB, the others < 3 kB) in about
one run in three. Zenoh's shared-memory transport (on by default) sends a sample over
``message_size_threshold`` (3 kB) between processes of one host as a reference into a
16 MB pool. A publisher process puts ``--n`` samples (reliable, congestion control BLOCK)
as fast as it can; a subscriber process takes ``--delay-ms`` per sample in its callback.
Without shared memory the publisher is held back for as long as it takes and every sample
arrives; with it, after ~5 s the publisher runs on and the rest is lost without a word
(measured here: 5.7–17.5 k of 20 k arrived, 3 runs of 3; off: 20 k of 20 k, 3 of 3). So
``rig.bus`` turns the shared-memory transport off.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

COMMON = r"""
import json, struct, sys, time, zenoh
ep, n, shm = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
"""

PUBLISHER = COMMON + r"""
size = int(sys.argv[4])
c.insert_json5("listen/endpoints", json.dumps([ep]))
s = zenoh.open(c)
p = s.declare_publisher("bench/shm", congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE)
while not p.matching_status.matching:
    time.sleep(0.01)
pad = bytes(size - 8)
t0 = time.monotonic()
for i in range(n):
    p.put(struct.pack("<Q", i) + pad)
print(json.dumps({"put_s": time.monotonic() - t0}), flush=True)
time.sleep(2)
p.undeclare(); s.close()
"""

SUBSCRIBER = COMMON + r"""
delay = float(sys.argv[4]) / 1e3
c.insert_json5("connect/endpoints", json.dumps([ep]))
s = zenoh.open(c)
got, last = [], [time.monotonic()]
def cb(sample):
    got.append(struct.unpack_from("<Q", sample.payload.to_bytes())[0])
    t = time.perf_counter() + delay
    while time.perf_counter() < t:       # a slow consumer
        pass
    last[0] = time.monotonic()
sub = s.declare_subscriber("bench/shm", cb)
while len(got) < n and time.monotonic() - last[0] < 8.0:
    time.sleep(0.05)
sub.undeclare(); s.close()
print(json.dumps({"got": len(got), "in_order": got == sorted(got)}), flush=True)
"""


def run(shm: bool, n: int, size: int, delay_ms: float) -> dict:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    flag = "1" if shm else "0"
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, str(n), flag, str(size)],
                           stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, ep, str(n), flag, str(delay_ms)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = json.loads(sub.communicate(timeout=600)[0])
    out.update(json.loads(pub.communicate(timeout=60)[0]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--size", type=int, default=4200, help="bytes per sample")
    ap.add_argument("--delay-ms", type=float, default=1.0, help="the consumer's time per sample")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    for _ in range(args.rounds):
        for shm in (True, False):
            r = run(shm, args.n, args.size, args.delay_ms)
            print(f"shared memory {'on ' if shm else 'off'}: {r['got']} of {args.n} samples of {args.size} B arrived "
                  f"(in order: {r['in_order']}); the publisher's puts took {r['put_s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
