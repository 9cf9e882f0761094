#!/usr/bin/env python3
"""Prints each answer `careful serve` publishes on /careful/prediction:o, with its thrift names.

Reads with YARP's own Python bindings (`import yarp`: the pip `yarp-middleware` build that
`scripts/setup.sh --yarp` makes, or conda-forge's `yarp-python`), a BufferedPortBottle connected
to the service. The field names, their types and the enum names come from the thrift file
(`--thrift`, by default the repository's `proto/careful.thrift`), not from this script, so a field
added to `struct Prediction` is printed by name as soon as the file has it. A Bottle that does not
match the struct (another count of values, a value of the wrong type, an enum value the file does
not define) stops the script with the field, the Bottle and exit status 1.

One line per answer on stdout, the envelope (the Stamp of the newest input the answer used) first:

  envelope count=9 time=1700000013.500000 | trial=3 protocol_trial=19 source=MOCAP stage=PARTIAL \
p_careful=0.930000 … reason=""

doubles with --precision decimals (default 6), enums by name, bools as true/false, strings
quoted as JSON. Messages about the connection go to stderr.

  read_predictions.py [--name /me/prediction:i] [--remote /careful/prediction:o]
                      [--count N] [--stage FINAL[,EARLY…]] [--thrift FILE] [--precision D]

Ctrl-C (or SIGTERM) closes the port and exits with status 0.
"""

import argparse
import json
import os
import queue
import signal
import sys
import threading
from pathlib import Path

import thrift_struct

# YARP prints its info lines ("Port … active at …") on stdout, where the answers go; YARP_QUIET
# keeps its warnings and errors (on stderr). Read when the library loads, so set before the import.
os.environ.setdefault("YARP_QUIET", "1")
try:
    import yarp
except ImportError as _e:
    sys.exit("read_predictions: cannot import yarp (%s): install YARP's Python bindings (scripts/setup.sh --yarp "
             "builds them into ~/.cache/careful/yarp-venv; or `pip install yarp-middleware`, or conda-forge "
             "`yarp-python`) and run this with that python" % _e)

DEFAULT_THRIFT = Path(__file__).resolve().parents[2] / "proto" / "careful.thrift"
STRUCT = "Prediction"
INTS = {"byte", "i8", "i16", "i32"}
# The vocab [fail] as YARP codes it: its characters as a little-endian 32-bit integer.
FAIL = int.from_bytes(b"fail", "little")


class Mismatch(Exception):
    """A Bottle that is not a value of the struct."""


def describe(v):
    """A YARP value as an error message shows it: its text and its kind."""
    for kind in ("Int8", "Int16", "Int32", "Int64", "Float32", "Float64", "Vocab32", "String", "List", "Blob"):
        if getattr(v, "is" + kind)():
            text = v.toString()
            if kind == "String":
                text = json.dumps(v.asString(), ensure_ascii=False)
            elif kind == "List":
                text = "(%s)" % text
            return "%s (%s)" % (text, kind.lower())
    return v.toString()


class FieldReader:
    """Reads one field's value from a Bottle value as YARP 3.5's generated WireReader does."""

    def __init__(self, idl, field):
        self.name = field.name
        self.id = field.id
        self.type = field.type
        kind = idl.resolve(field.type)
        self.enum = None
        if kind in idl.enums:
            self.enum = {v: k for k, v in idl.enums[kind].items()}
            self.kind = "enum"
        elif kind in INTS or kind in ("i64", "double", "bool", "string"):
            self.kind = kind
        else:
            raise thrift_struct.ThriftError(
                "%s:%d: field %s has type %s, which this reader cannot print "
                "(it knows bool, i8, i16, i32, i64, double, string and enums)" % (idl.path, field.line, field.name, field.type)
            )

    def read(self, v):
        """The field's Python value; raises Mismatch when `v` cannot be one."""
        if self.kind in INTS:
            if v.isInt8() or v.isInt16() or v.isInt32():
                return v.asInt32()
            if v.isVocab32():
                return v.asVocab32()
        elif self.kind == "i64":
            if v.isInt8() or v.isInt16() or v.isInt32() or v.isInt64():
                return v.asInt64()
        elif self.kind == "double":
            if v.isFloat64() or v.isFloat32() or v.isInt8() or v.isInt16() or v.isInt32() or v.isInt64():
                return v.asFloat64()
        elif self.kind == "bool":
            # An int32 or a vocab: true unless 0 or [fail].
            if v.isInt32():
                return v.asInt32() != 0
            if v.isVocab32():
                return v.asVocab32() not in (0, FAIL)
        elif self.kind == "string":
            if v.isString() or v.isVocab32():
                return v.asString() if v.isString() else v.toString()
        elif v.isInt32():
            code = v.asInt32()
            if code in self.enum:
                return self.enum[code]
            names = ", ".join("%s=%d" % (n, c) for c, n in sorted(self.enum.items()))
            raise Mismatch("field %s (%s): %d is not a value of enum %s (%s)" % (self.name, self.type, code, self.type, names))
        raise Mismatch("field %s (%s): got %s" % (self.name, self.type, describe(v)))

    def text(self, value, precision):
        """The value as printed."""
        if self.kind == "double":
            return "%.*f" % (precision, value)
        if self.kind == "bool":
            return "true" if value else "false"
        if self.kind == "string":
            return json.dumps(value, ensure_ascii=False)
        return str(value)


def struct_readers(idl):
    """One FieldReader per field of the Prediction struct, in the order YARP writes them."""
    return [FieldReader(idl, f) for f in idl.struct(STRUCT)]


def decode(bottle, readers):
    """The (name, value) pairs of one Bottle; raises Mismatch naming what differs."""
    n, want = bottle.size(), len(readers)
    if n != want:
        if n < want:
            missing = ", ".join("%s (%s)" % (r.name, r.type) for r in readers[n:])
            more = "no value for " + missing
        else:
            more = "value %d, %s, is in no field" % (want + 1, describe(bottle.get(want)))
        raise Mismatch("the Bottle has %d values, the struct %d fields: %s" % (n, want, more))
    pairs = []
    for i, r in enumerate(readers):
        try:
            pairs.append((r, r.read(bottle.get(i))))
        except Mismatch as e:
            raise Mismatch("value %d of %d: %s" % (i + 1, n, e))
    return pairs


def line(envelope, pairs, precision):
    """One answer as printed: the envelope, then every field as name=value."""
    env = "envelope none" if envelope is None else "envelope count=%d time=%.*f" % (envelope[0], precision, envelope[1])
    return env + " | " + " ".join("%s=%s" % (r.name, r.text(v, precision)) for r, v in pairs)


def arguments(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--name", default="/read_predictions/%d:i" % os.getpid(), help="the local port (default: /read_predictions/PID:i)")
    p.add_argument("--remote", default="/careful/prediction:o", help="the service's prediction port (default: %(default)s)")
    p.add_argument("--count", type=int, help="stop after printing N answers")
    p.add_argument("--stage", action="append", default=[], metavar="STAGE[,STAGE…]",
                   help="print only answers of these stages (names from the thrift enum, any case; repeatable)")
    p.add_argument("--thrift", default=str(DEFAULT_THRIFT), help="the thrift file with struct Prediction (default: %(default)s)")
    p.add_argument("--precision", type=int, default=6, metavar="D", help="decimals of doubles (default: %(default)s)")
    a = p.parse_args(argv)
    if a.count is not None and a.count < 1:
        p.error("--count must be at least 1")
    if not 0 <= a.precision <= 17:
        p.error("--precision must be between 0 and 17")
    return p, a


def stage_filter(parser, args, readers):
    """The set of stage names to print (None: all), checked against the thrift enum."""
    wanted = {s.strip().upper() for arg in args.stage for s in arg.split(",") if s.strip()}
    if not wanted:
        return None
    stage = next((r for r in readers if r.name == "stage"), None)
    if stage is None or stage.enum is None:
        parser.error("--stage: struct %s in %s has no enum field `stage`" % (STRUCT, args.thrift))
    unknown = wanted - set(stage.enum.values())
    if unknown:
        parser.error("--stage: %s not a value of enum %s in %s (%s)" % (
            ", ".join(sorted(unknown)), stage.type, args.thrift, ", ".join(stage.enum[c] for c in sorted(stage.enum))))
    return wanted


def read_loop(port, readers, out, stop):
    """On a thread (so that Ctrl-C reaches the main one): read, decode, hand on; None at the end."""
    while not stop.is_set():
        b = port.read(True)
        if b is None:  # interrupted, or the port closed
            break
        st = yarp.Stamp()
        port.getEnvelope(st)
        envelope = (st.getCount(), st.getTime()) if st.isValid() else None
        try:
            out.put((envelope, decode(b, readers), None))
        except Mismatch as e:
            out.put((envelope, None, "%s\n  the Bottle: %s" % (e, b.toString())))
            break
    out.put(None)


def fail(msg):
    print("read_predictions: " + msg, file=sys.stderr, flush=True)
    return 1


def interrupted(*_):
    raise KeyboardInterrupt


def print_answers(args, port, readers, stages):
    """Prints answers until --count, Ctrl-C, SIGTERM or a Bottle that does not match; exit code."""
    answers, stop = queue.Queue(), threading.Event()
    reader = threading.Thread(target=read_loop, args=(port, readers, answers, stop), daemon=True)
    reader.start()
    printed, status = 0, 0
    stage = next((r for r in readers if r.name == "stage"), None)
    try:
        while args.count is None or printed < args.count:
            try:
                item = answers.get(timeout=0.5)
            except queue.Empty:
                continue
            if item is None:
                break
            envelope, pairs, error = item
            if error:
                status = fail("an answer from %s does not match struct %s of %s: %s\n  (is that the thrift file of the "
                              "service that publishes it? --thrift names another)" % (args.remote, STRUCT, args.thrift, error))
                break
            if stages is not None and dict((r.name, v) for r, v in pairs)[stage.name] not in stages:
                continue
            print(line(envelope, pairs, args.precision), flush=True)
            printed += 1
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        stop.set()
        port.interrupt()
        reader.join(5)
    return status


def main(argv):
    parser, args = arguments(argv)
    try:
        readers = struct_readers(thrift_struct.parse_file(args.thrift))
    except OSError as e:
        return fail("cannot read the thrift file %s: %s (--thrift names it)" % (args.thrift, e.strerror or e))
    except thrift_struct.ThriftError as e:
        return fail(str(e))
    stages = stage_filter(parser, args, readers)
    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)
    yarp.Network.init()
    try:
        if not yarp.Network.checkNetwork(5.0):
            return fail("no YARP name server answers (conf file %s): start yarpserver or `careful yarp server`, "
                        "or set the conf with `yarp conf IP PORT`" % yarp.Network.getConfigFile())
        port = yarp.BufferedPortBottle()
        # Strict: keep every answer until it is read (the default keeps only the newest one).
        port.setStrict()
        if not port.open(args.name):
            return fail("cannot open the port %s (is the name taken? --name picks another)" % args.name)
        try:
            if not yarp.Network.connect(args.remote, args.name):
                return fail("cannot connect %s to %s: is careful serve running? (`yarp name list` shows the "
                            "ports the name server knows; --remote names another)" % (args.remote, args.name))
            print("read_predictions: reading %s on %s (struct %s of %s, %d fields)" % (
                args.remote, args.name, STRUCT, args.thrift, len(readers)), file=sys.stderr, flush=True)
            return print_answers(args, port, readers, stages)
        finally:
            port.close()
    except KeyboardInterrupt:
        return 0
    finally:
        yarp.Network.fini()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
