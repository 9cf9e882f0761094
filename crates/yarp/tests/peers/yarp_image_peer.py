#!/usr/bin/env python3
"""A real YARP 3.5 image peer for the interop tests (run with the YARP venv's python).

  yarp_image_peer.py write --name /y/img --to /our/r --carrier tcp --n 3 [--mono] [--width W --height H]
      writes N images with envelope Stamp(k, 1600000000 + 0.045 k); pixel (x, y) of image k is
      r = (x + k) % 256, g = y % 256, b = (x * y + k) % 256 (mono: (x + y + k) % 256)
  yarp_image_peer.py read --name /y/r --n 3
      prints one line per image: "<count> <time> <pixel code> <w> <h> <sum of all bytes mod 2^32>"

The tests compare against the same pattern computed in Rust, so nothing here is a hard-coded result.
"""
import argparse
import sys
import time

import yarp


def fill(img, k, mono):
    w, h = img.width(), img.height()
    if mono:
        # ImageMono pixels are not settable from Python: build the rows, then copy them in.
        buf = bytearray((x + y + k) % 256 for y in range(h) for x in range(w))
        src = yarp.ImageMono()
        src.setExternal(buf, w, h)
        img.copy(src)
        return
    for y in range(h):
        for x in range(w):
            p = img.pixel(x, y)
            p.r = (x + k) % 256
            p.g = y % 256
            p.b = (x * y + k) % 256


def write(a):
    port = yarp.BufferedPortImageMono() if a.mono else yarp.BufferedPortImageRgb()
    port.open(a.name)
    if not yarp.Network.connect(a.name, a.to, a.carrier):
        sys.exit("connect %s -> %s failed" % (a.name, a.to))
    deadline = time.time() + 20
    while port.getOutputCount() < 1 and time.time() < deadline:
        time.sleep(0.01)
    for k in range(a.n):
        img = port.prepare()
        img.resize(a.width, a.height)
        fill(img, k, a.mono)
        port.setEnvelope(yarp.Stamp(k, 1600000000 + 0.045 * k))
        port.writeStrict()
    port.waitForWrite()
    time.sleep(0.3)
    port.close()


def read(a):
    port = yarp.BufferedPortImageRgb()
    port.open(a.name)
    print("ready", flush=True)
    for _ in range(a.n):
        img = port.read(True)
        if img is None:
            break
        st = yarp.Stamp()
        port.getEnvelope(st)
        total = 0
        for y in range(img.height()):
            for x in range(img.width()):
                p = img.pixel(x, y)
                total += p.r + p.g + p.b
        print("%d %.6f rgb %d %d %d" % (st.getCount(), st.getTime(), img.width(), img.height(), total % 2**32), flush=True)
    port.close()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["write", "read"])
    p.add_argument("--name", required=True)
    p.add_argument("--to")
    p.add_argument("--carrier", default="tcp")
    p.add_argument("--n", type=int, default=3)
    p.add_argument("--mono", action="store_true")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    a = p.parse_args()
    yarp.Network.init()
    {"write": write, "read": read}[a.role](a)
    yarp.Network.fini()


if __name__ == "__main__":
    main()
