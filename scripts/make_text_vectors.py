#!/usr/bin/env python3
"""Golden vectors for the text form of a Bottle, from real YARP 3.5's own parser.

Feeds lines to `yarp.Bottle.fromString` (the YARP 3.5 Python bindings that
`scripts/setup.sh --yarp` builds) and writes what YARP made of each: the value tree, one
`[tag, value]` pair per element, to `proto/vectors/text-parse.json`. The lines are hand-picked
oddities (octal, hex, lone signs, overflow, escapes, blobs, nesting) and a seeded random sample
over the alphabets the property tests use. `crates/yarp-proto/tests/it/text_vectors.rs` checks
`Bottle::parse_text` against the file; nothing of ours is run here.

    ~/.cache/careful/yarp-venv/bin/python scripts/make_text_vectors.py [OUT.json]
"""
import json
import random
import struct
import sys

import yarp

HAND_PICKED = [
    "1 2.5 hello (3 4) [ok] {1 2 255}",
    "0x1F 010 - 10.0.0.10 5000000000 true false null nan",
    "a,b \"x y\" \"true\"",
    "0x1.8 1e5e3 99999999999999999999 -99999999999999999999 09 -x5 0x 0X 0xG",
    "+ - . .. -. +. .5 5. -.5 +.5e3 1e 1e+ 1e- e5 E5 +e5",
    "inf -inf +inf nan -nan NaN Inf infinity",
    "0x7fffffff 0x80000000 0xffffffff 0x100000000 0x123456789 -0x1 +0x1 0x-1",
    "2147483647 2147483648 -2147483648 -2147483649 9223372036854775807 9223372036854775808",
    "00 000 007 008 0.0 -0 +0 -0.0 0e0 0x0",
    "1-2 1+2 1e5-3 --1 ++1 +-1 -+1 0-1 0+",
    "[] [a] [abcd] [abcde] [a b] ( ) () {} { } {true false} {1.9 -1 256 x}",
    "\"\" \"a\\\"b\" \"a\\\\b\" \"a\\nb\" \"a\\rb\" \"a\\0b\" \"a\\qb\" \\x \"",
    "((((1)))) (1 (2 (3 (4 x)))) (a,b) {(1 2) 3}",
    "é \"é\" [é] ée 1é",
    "x,y,,z  ,  1,2",
    "true\tfalse\nnull\r1",
]

NOISE = "0123456789abcdefxXeEinul.+- \"(){}[],\t\n\\é"


def number_word(rng):
    sign = rng.choice(["", "", "-", "+"])
    kind = rng.randrange(7)
    if kind == 0:
        return sign + "0x" + "".join(rng.choice("0123456789abcdef") for _ in range(rng.randint(1, 10)))
    if kind == 1:
        s = "".join(rng.choice("0123456789") for _ in range(rng.randint(0, 22)))
        if rng.random() < 0.6:
            s += "." + "".join(rng.choice("0123456789") for _ in range(rng.randint(0, 22)))
        if rng.random() < 0.4:
            s += rng.choice("eE") + rng.choice(["", "-", "+"]) + str(rng.randint(0, 400))
        return sign + s
    return sign + rng.choice(["inf", "nan", "null", "true", "false", "abc", "[set]", "[]", "x1"])


def lines(rng, n):
    out = list(HAND_PICKED)
    for _ in range(n):
        if rng.random() < 0.5:
            out.append("".join(rng.choice(NOISE) for _ in range(rng.randint(0, 40))))
        else:
            out.append(" ".join(number_word(rng) for _ in range(rng.randint(0, 12))))
    return out


def tree(b):
    """YARP's values as [tag, value] pairs; floats by their bits (NaN as "nan")."""
    out = []
    for i in range(b.size()):
        v = b.get(i)
        code = v.getCode()
        if v.isList():
            out.append(["list", tree(v.asList())])
        elif v.isBlob():
            text = v.toString().strip()
            out.append(["blob", [int(x) for x in text.split()] if text else []])
        elif v.isVocab32():
            out.append(["vocab", v.asVocab32()])
        elif v.isString():
            out.append(["string", v.asString()])
        elif v.isFloat64():
            x = v.asFloat64()
            out.append(["float64", "nan" if x != x else struct.pack(">d", x).hex()])
        elif code == 1:
            out.append(["int32", v.asInt32()])
        elif code == 17:
            out.append(["int64", v.asInt64()])
        else:
            raise SystemExit(f"unexpected YARP value code {code} in {b.toString()!r}")
    return out


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "proto/vectors/text-parse.json"
    rng = random.Random(20260518)
    vectors = []
    for line in lines(rng, 1500):
        b = yarp.Bottle()
        b.fromString(line)
        vectors.append({"text": line, "values": tree(b)})
    header = {
        "source": "yarp.Bottle.fromString of YARP 3.5.0 (yarp-middleware 3.5.0 Python bindings), "
        "scripts/make_text_vectors.py",
        "format": "values: one [tag, value] per element; float64 as the big-endian hex of its bits "
        "(NaN as \"nan\"); blob as its bytes; vocab as its int32 code",
    }
    with open(out, "w", encoding="utf-8") as f:
        f.write(json.dumps(header, ensure_ascii=False)[:-1] + ', "vectors": [\n')
        f.write(",\n".join(json.dumps(v, ensure_ascii=False) for v in vectors))
        f.write("\n]}\n")
    print(f"{out}: {len(vectors)} lines", file=sys.stderr)


if __name__ == "__main__":
    main()
