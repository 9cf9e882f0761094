#!/usr/bin/env python3
"""Real YARP 3.5 baseline for `crates/yarp/benches/yarp_throughput.rs`, run with the YARP venv's python.

Two roles, each its own process so the GIL does not serialise sender and receiver:

  bench_yarp.py reader --name /b/r --n N --kind bottle|image      # one-way sink, prints JSON stats
  bench_yarp.py writer --name /b/w --to /b/r --carrier tcp --n N --kind bottle|image
  bench_yarp.py echo   --name /b/e                                # replies to every message
  bench_yarp.py rpc    --name /b/c --to /b/e --carrier tcp --n N --kind bottle|image  # round trips, JSON

The name server is found the usual YARP way (YARP_CONFIG_HOME); the Rust bench starts an
isolated `yarpserver` on loopback first. Messages: a Bottle of 60 float64, or a 320x240 rgb image.
"""
import argparse
import json
import sys
import time

import yarp


def make_bottle():
    b = yarp.Bottle()
    for i in range(60):
        b.addFloat64(i * 0.5 + 0.25)
    return b


def make_image():
    img = yarp.ImageRgb()
    img.resize(320, 240)
    img.zero()
    return img


def wait_connected(port, timeout=20.0):
    deadline = time.time() + timeout
    while port.getOutputCount() < 1:
        if time.time() > deadline:
            sys.exit("writer: no connection after %.0f s" % timeout)
        time.sleep(0.01)


def reader(a):
    port = yarp.BufferedPortImageRgb() if a.kind == "image" else yarp.BufferedPortBottle()
    port.setStrict(True)
    port.open(a.name)
    print("ready", flush=True)
    first = last = None
    got = 0
    while got < a.n:
        m = port.read(True)
        if m is None:
            break
        now = time.perf_counter()
        if first is None:
            first = now
        last = now
        got += 1
    port.close()
    rate = (got - 1) / (last - first) if got > 1 and last > first else 0.0
    print(json.dumps({"received": got, "per_s": rate}), flush=True)


def writer(a):
    port = yarp.BufferedPortImageRgb() if a.kind == "image" else yarp.BufferedPortBottle()
    port.open(a.name)
    if not yarp.Network.connect(a.name, a.to, a.carrier):
        sys.exit("writer: connect %s -> %s (%s) failed" % (a.name, a.to, a.carrier))
    wait_connected(port)
    proto = make_image() if a.kind == "image" else make_bottle()
    for i in range(a.n):
        m = port.prepare()
        m.copy(proto)
        port.writeStrict()
    port.waitForWrite()
    time.sleep(0.5)
    port.close()


def echo(a):
    port = yarp.Port()
    port.open(a.name)
    print("ready", flush=True)
    b = yarp.Bottle()
    while True:
        if not port.read(b, True):
            break
        port.reply(b)


def rpc(a):
    port = yarp.Port()
    port.open(a.name)
    if not yarp.Network.connect(a.name, a.to, a.carrier):
        sys.exit("rpc: connect failed")
    wait_connected(port)
    msg = make_bottle()
    if a.kind == "image":
        # an image-sized request: 320*240*3 bytes as one string element (the Python bindings
        # cannot build a blob); the Rust side sends the same
        msg = yarp.Bottle()
        msg.addString("a" * (320 * 240 * 3))
    reply = yarp.Bottle()
    lat = []
    for i in range(a.n):
        t0 = time.perf_counter()
        port.write(msg, reply)
        lat.append(time.perf_counter() - t0)
    port.close()
    lat.sort()
    print(json.dumps({"n": len(lat), "p50_us": lat[len(lat) // 2] * 1e6, "p99_us": lat[int(len(lat) * 0.99)] * 1e6}), flush=True)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["reader", "writer", "echo", "rpc"])
    p.add_argument("--name", required=True)
    p.add_argument("--to")
    p.add_argument("--carrier", default="tcp")
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--kind", choices=["bottle", "image"], default="bottle")
    a = p.parse_args()
    yarp.Network.init()
    {"reader": reader, "writer": writer, "echo": echo, "rpc": rpc}[a.role](a)
    yarp.Network.fini()


if __name__ == "__main__":
    main()
