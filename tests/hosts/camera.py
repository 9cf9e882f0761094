#!/usr/bin/env python3
"""The camera PC of the test bed (tests/it/hosts.rs), run with the YARP 3.5 venv's python.

  camera.py --name /cfl/cam/left --folder SESSION/camera --t0 T0 --go-at EPOCH

Publishes a recorded camera (a yarpdatadumper image folder: data.log lines
`count tx rx file [rgb]` and binary PPM files) on a real YARP BufferedPortImageRgb, each image
with its recorded envelope Stamp(count, tx), sent when this host's clock reaches
EPOCH + (rx - T0): the MoCap replay on another host starts at EPOCH too, so both play the same
session together. Restarted with the same EPOCH (the camera process killed and started again),
it goes on from where the schedule is now, as a camera that rebooted does. The loop ends by
itself at the folder's end, or after --seconds. Prints "ready" once the port is open, then one
"sent N" line at the end.
"""
import argparse
import signal
import sys
import time

import yarp


def read_ppm(path):
    with open(path, "rb") as f:
        data = f.read()
    # Binary PPM: "P6", width, height, maxval, each followed by one whitespace byte.
    fields, pos = [], 0
    while len(fields) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        start = pos
        while not data[pos:pos + 1].isspace():
            pos += 1
        fields.append(data[start:pos])
    if fields[0] != b"P6":
        raise ValueError("%s: not a binary PPM" % path)
    w, h = int(fields[1]), int(fields[2])
    return w, h, bytearray(data[pos + 1:pos + 1 + 3 * w * h])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--name", required=True)
    p.add_argument("--folder", required=True)
    p.add_argument("--t0", type=float, required=True)
    p.add_argument("--go-at", type=float, required=True)
    p.add_argument("--seconds", type=float, default=120.0)
    a = p.parse_args()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    entries = []
    with open(a.folder + "/data.log") as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 4:
                entries.append((int(parts[0]), float(parts[1]), float(parts[2]), parts[3]))
    yarp.Network.init()
    port = yarp.BufferedPortImageRgb()
    if not port.open(a.name):
        sys.exit("cannot open " + a.name)
    print("ready", flush=True)
    deadline = time.time() + a.seconds
    sent = 0
    for count, tx, rx, name in entries:
        if stop or time.time() > deadline:
            break
        due = a.go_at + (rx - a.t0)
        wait = due - time.time()
        if wait < -0.02:
            continue  # its time passed while this camera was down
        if wait > 0:
            time.sleep(wait)
        w, h, buf = read_ppm(a.folder + "/" + name)
        src = yarp.ImageRgb()
        src.setExternal(buf, w, h)
        img = port.prepare()
        img.copy(src)
        port.setEnvelope(yarp.Stamp(count, tx))
        port.write()
        sent += 1
    # Let the last image leave before the port closes.
    time.sleep(0.3)
    print("sent %d" % sent, flush=True)
    port.close()


if __name__ == "__main__":
    main()
