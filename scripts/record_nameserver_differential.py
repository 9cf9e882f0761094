#!/usr/bin/env python3
"""Records a real yarpserver's replies to a fixed list of name-server requests.

Usage: record_nameserver_differential.py YARP_BIN_DIR OUT.json [PORT]

Starts `yarpserver --read --socket PORT` (default 21500) on loopback in a fresh, isolated
YARP_CONFIG_HOME, sends every request below on its own connection over three transports
(raw `NAME_SERVER` line; `CONNACK` text carrier with a `d` message; `tcp` carrier with a `d`
message holding a binary Bottle), writes the exact request and reply bytes as hex to OUT.json,
and stops the server (its own process group) again. tests/it/nameserver.rs replays the requests
against our server and compares the replies.
"""
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time

RAW = [
    "list", "query /root", "register /a", "register /b tcp", "register /c ... ... 0",
    "register /d tcp 10.0.0.9 23456", "register ...", "register =x", "register /m mcast",
    "register /e ... ... -1 yarp/image", "register /f topic", "query /e", "query tcp://a",
    "query /nope", "list /a", "list /tmp", "set /a offers tcp text fast_tcp", "set /a ips 127.0.0.1 ::1",
    "get /a offers", "get /a host", "get /a socket", "get /nope x", "check /a offers tcp",
    "check /a offers udp", "route /a /b", "gc", "help", "runners", "announce /a", "announce /a 0",
    "frob", "", "bot announce /a", "bot query /a", "bot query /nope", "bot list", "bot get /a offers", "bot set /a k 1 2",
    "bot register /g", "bot unregister /g", "bot unregister /nope", "bot help", "unregister /a",
    "register /b", "unregister /b", "register /new", "register /b", "set /nope k v", "set /a k",
    "unregister /tmp/port/1", "register ...", "list",
]
TEXT_ACK = ["list", "bot list", "gc", "query /root", "announce /x", "bot query /nope", "register /ta", "help"]
TCP = ["list", "bot list", "gc", "query /root", "announce /x", "bot query /root", "register /tb",
       "register /tc tcp 1.2.3.4 30000"]
# Whole raw conversations testing the name_ser framing: no line end; two requests on one
# connection; a Bottle left open across a line end (the next 12 bytes are swallowed); a
# missing space after NAME_SERVER; an empty request; a backslash continuation.
RAW_BYTES = [
    ("no line end", b"NAME_SERVER query /root"),
    ("two requests", b"NAME_SERVER query /root\nNAME_SERVER query /nope\n"),
    ("open list", b"NAME_SERVER query (a\nb)\n"),
    ("no space", b"NAME_SERVERquery /root\n"),
    ("empty", b"NAME_SERVER \r\n"),
    ("continuation", b"NAME_SERVER query /root\\\nNAME_SERVER query /root\n"),
]
# Whole text_ack conversations that are not a `d` message: `*` is what `yarp ping` sends.
# Admin messages (key `a`): `[ver]` is what `yarp exists` checks.
TEXT_ACK_BYTES = [
    ("describe", b"CONNACK <ping>\r\n*\r\n"),
    ("describe as /me", b"CONNACK /me\r\n*\r\n"),
    ("admin [ver]", b"CONNACK admin\r\na\r\n[ver]\r\n"),
    ("admin unknown", b"CONNACK admin\r\na\r\nfoo\r\n"),
]
ACK = b"YA\x00\x00\x00\x00RP"


def converse(port, data, done, half_close=False):
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(data)
    if half_close:
        # The server keeps a name_ser connection open for more requests until the client's EOF.
        s.shutdown(socket.SHUT_WR)
    out = b""
    while not done(out):
        try:
            d = s.recv(65536)
        except socket.timeout:
            raise SystemExit(f"timeout waiting for reply to {data!r}; got {out!r}")
        if not d:
            break
        out += d
    s.close()
    return out


def raw_request(line):
    return b"NAME_SERVER " + line.encode() + b"\n"


def text_ack_request(line):
    return b"CONNACK admin\r\nd\r\n" + line.encode() + b"\r\n"


def tcp_request(line):
    words = line.split()
    elems = b""
    for w in words:
        try:
            elems += struct.pack("<ii", 1, int(w))
        except ValueError:
            b = w.encode()
            elems += struct.pack("<ii", 4, len(b)) + b
    body = struct.pack("<ii", 256, len(words)) + elems
    cmd = b"\x02\x00\x00\x00~\x00\x00\x01d\x00"
    index = b"YA\x0a\x00\x00\x00RP" + bytes([2, 1]) + b"\xff" * 8 + struct.pack("<iii", len(cmd), len(body), 0)
    return b"YA\xe4\x1e\x00\x00RP" + struct.pack("<i", 6) + b"admin\x00" + index + cmd + body


def main():
    bin_dir, out_path = sys.argv[1], sys.argv[2]
    port = int(sys.argv[3]) if len(sys.argv) > 3 else 21500
    conf = tempfile.mkdtemp()
    with open(os.path.join(conf, "yarp.conf"), "w") as f:
        f.write(f"127.0.0.1 {port} yarp\n")
    env = dict(os.environ, YARP_CONFIG_HOME=conf)
    env.pop("YARP_NAMESPACE", None)
    server = subprocess.Popen([os.path.join(bin_dir, "yarpserver"), "--read", "--socket", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        for _ in range(200):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.05)
        rows = []
        for line in RAW:
            req = raw_request(line)
            rep = converse(port, req, lambda o: False, half_close=True)
            rows.append({"transport": "raw", "request": line, "request_hex": req.hex(), "reply_hex": rep.hex()})
        for label, req in RAW_BYTES:
            rep = converse(port, req, lambda o: False, half_close=True)
            rows.append({"transport": "raw", "request": label, "request_hex": req.hex(), "reply_hex": rep.hex()})
        for line in TEXT_ACK:
            req = text_ack_request(line)
            rep = converse(port, req, lambda o: o.endswith(b"<ACK>\r\n"))
            rows.append({"transport": "text_ack", "request": line, "request_hex": req.hex(), "reply_hex": rep.hex()})
        for label, req in TEXT_ACK_BYTES:
            rep = converse(port, req, lambda o: o.endswith(b"<ACK>\r\n"))
            rows.append({"transport": "text_ack", "request": label, "request_hex": req.hex(), "reply_hex": rep.hex()})
        for line in TCP:
            req = tcp_request(line)
            rep = converse(port, req, lambda o: len(o) > 16 and o.endswith(ACK))
            rows.append({"transport": "tcp", "request": line, "request_hex": req.hex(), "reply_hex": rep.hex()})
        with open(out_path, "w") as f:
            json.dump({"server_port": port, "rows": rows}, f, indent=1)
            f.write("\n")
        print(f"recorded {len(rows)} exchanges from yarpserver on port {port}")
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=10)


if __name__ == "__main__":
    main()
