#!/usr/bin/env python3
"""Copies the name-server connections (acceptor port 10000) out of the YARP capture transcripts.

Usage: extract_nameserver_vectors.py CAPTURE_DIR OUT_DIR

For each transcript CAPTURE_DIR/<scenario>.txt it writes OUT_DIR/<scenario>.json: a list of
{"connection", "request_hex", "reply_hex", "request_text", "reply_text"}, in the order the
connections were opened. request = every byte the client sent, reply = every byte yarpserver
answered (segment boundaries dropped: they carry no meaning). The *_text fields are only for
reading (bytes decoded as Latin-1); tests use the hex.
"""
import json
import re
import sys
from pathlib import Path

CONN = re.compile(r"=== connection (\d+): initiator port (\d+) -> acceptor port (\d+)")
HEX = re.compile(r"^((?:[0-9a-f]{2} )*[0-9a-f]{2})  \|")
SCENARIOS = ["bottles-tcp", "bottles-fast_tcp", "bottles-text", "image", "rpc"]


def connections(path):
    conns, cur, last = [], None, None
    for line in path.read_text().splitlines():
        m = CONN.match(line)
        if m:
            cur = {"connection": int(m[1]), "acceptor": int(m[3]), ">>": bytearray(), "<<": bytearray()}
            conns.append(cur)
            continue
        if line[:3] in (">> ", "<< ", "   "):
            hm = HEX.match(line[3:])
            if not hm:
                raise SystemExit(f"{path}: cannot read hex in {line!r}")
            data = bytes(int(x, 16) for x in hm[1].split())
            if line[:2] != "  ":
                last = line[:2]
            cur[last].extend(data)
    return conns


def main():
    src, out = Path(sys.argv[1]), Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    for name in SCENARIOS:
        rows = []
        for c in connections(src / f"{name}.txt"):
            if c["acceptor"] != 10000:
                continue
            req, rep = bytes(c[">>"]), bytes(c["<<"])
            rows.append({
                "connection": c["connection"],
                "request_hex": req.hex(),
                "reply_hex": rep.hex(),
                "request_text": req.decode("latin-1"),
                "reply_text": rep.decode("latin-1"),
            })
        (out / f"{name}.json").write_text(json.dumps(rows, indent=1) + "\n")
        print(f"{name}: {len(rows)} name-server connections")


if __name__ == "__main__":
    main()
