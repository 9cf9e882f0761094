"""Unit tests of the examples' thrift parser and Bottle decoding (no network: Bottles are built
from their text). Run with the YARP venv's python:

  $CAREFUL_YARP_BIN/python -m unittest discover -s examples/python/tests

(`tests/it/python_clients.rs` runs them, and the examples themselves against `careful serve`.)
"""

import io
import os
import sys
import unittest
from contextlib import redirect_stderr
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import read_predictions as rp  # noqa: E402
import thrift_struct as ts  # noqa: E402
import yarp  # noqa: E402

IDL = """
namespace yarp demo   // a comment
# another comment
/* a block
   comment */
include "other.thrift"
typedef i32 Count (yarp.type = "int")
const list<i32> PRIMES = [2, 3, 5]
enum Colour { RED, GREEN = 5, BLUE; CYAN = 0x10, MAGENTA }
struct Sample {
    1: required Count n = 3;
    2: optional double x (yarp.name = "ex"),
    3: Colour colour
    4: bool ok;
    5: string label;
    6: i64 big;
}
service Demo extends Base {
    list<string> get_status(1: i32 a);
    oneway void poke();
}
"""


def bottle(text):
    b = yarp.Bottle()
    b.fromString(text)
    return b


class ParserTest(unittest.TestCase):
    def test_the_subset_yarpidl_thrift_takes(self):
        idl = ts.parse_text(IDL)
        self.assertEqual(idl.enums["Colour"], {"RED": 0, "GREEN": 5, "BLUE": 6, "CYAN": 16, "MAGENTA": 17})
        fields = idl.struct("Sample")
        self.assertEqual([(f.id, f.type, f.name) for f in fields], [
            (1, "Count", "n"), (2, "double", "x"), (3, "Colour", "colour"),
            (4, "bool", "ok"), (5, "string", "label"), (6, "i64", "big")])
        self.assertEqual(idl.resolve("Count"), "i32")
        self.assertEqual(set(idl.structs), {"Sample"})

    def test_errors_name_the_file_and_line(self):
        cases = [
            ("struct A {\n  1: i32 x\n  2: i32 x\n}", "f.thrift:3: struct A has two fields named x"),
            ("struct A {\n  1: i32 x\n  1: i32 y\n}", "f.thrift:3: struct A has two fields with id 1"),
            ("\nenum E {\n A = x }", "f.thrift:3: expected an integer, found 'x'"),
            ("enum E { A, A }", "f.thrift:1: enum E names A twice"),
            ("struct A { 1: i32 }", "f.thrift:1: expected a field name, found '}'"),
            ("struct A {", "expected a type, found end of file"),
            ("\n\nwhat", "f.thrift:3: expected namespace, include, typedef, const, enum, struct or service"),
            ("struct A { 1: i32 x; } @", "f.thrift:1: unexpected character '@'"),
            ("typedef A B\ntypedef B A\nstruct Prediction { 1: A a }", "f.thrift: typedef"),
        ]
        for text, want in cases:
            with self.subTest(text=text):
                with self.assertRaises(ts.ThriftError) as e:
                    rp.struct_readers(ts.parse_text(text, "f.thrift"))
                self.assertIn(want, str(e.exception))

    def test_a_missing_struct_lists_the_ones_there(self):
        with self.assertRaises(ts.ThriftError) as e:
            ts.parse_text(IDL, "f.thrift").struct("Prediction")
        self.assertIn("no struct Prediction (structs: Sample)", str(e.exception))

    def test_the_repositorys_file_parses_and_every_field_has_a_reader(self):
        idl = ts.parse_file(rp.DEFAULT_THRIFT)
        readers = rp.struct_readers(idl)
        self.assertGreaterEqual(len(readers), 17)
        self.assertEqual(readers[2].name, "source")
        self.assertEqual(sorted(readers[3].enum.values()), ["EARLY", "FINAL", "PARTIAL", "SKIPPED"])


def sample_readers(text=IDL):
    idl = ts.parse_text(text.replace("struct Sample", "struct Prediction"), "f.thrift")
    return rp.struct_readers(idl)


class DecodeTest(unittest.TestCase):
    def decode(self, text):
        return [(r.name, v) for r, v in rp.decode(bottle(text), sample_readers())]

    def test_values_as_the_generated_reader_takes_them(self):
        self.assertEqual(self.decode('3 2.5 5 [ok] "a b" 7'),
                         [("n", 3), ("x", 2.5), ("colour", "GREEN"), ("ok", True), ("label", "a b"), ("big", 7)])
        # A double from an integer, a bool from 0 / [fail] / 1, a string from a vocab.
        got = dict(self.decode("3 2 0 [fail] [hi] 7"))
        self.assertEqual((got["x"], got["ok"], got["label"]), (2.0, False, "hi"))
        self.assertTrue(dict(self.decode("3 2 0 1 x 7"))["ok"])

    def test_a_bottle_that_is_not_the_struct_says_what_differs(self):
        cases = [
            ('3 2.5 5 [ok] "a"', "the Bottle has 5 values, the struct 6 fields: no value for big (i64)"),
            ("3 2.5", "no value for colour (Colour), ok (bool), label (string), big (i64)"),
            ('3 2.5 5 [ok] "a" 7 8', "the Bottle has 7 values, the struct 6 fields: value 7, 8 (int32), is in no field"),
            ('3 2.5 4 [ok] "a" 7', "value 3 of 6: field colour (Colour): 4 is not a value of enum Colour (RED=0, GREEN=5"),
            ('"three" 2.5 5 [ok] "a" 7', 'value 1 of 6: field n (Count): got "three" (string)'),
            ('3 [ok] 5 [ok] "a" 7', "value 2 of 6: field x (double): got ok (vocab32)"),
            ('3 2.5 5 [ok] 4 7', "value 5 of 6: field label (string): got 4 (int32)"),
            ('3 2.5 5 [ok] "a" (1 2)', "value 6 of 6: field big (i64): got (1 2) (list)"),
        ]
        for text, want in cases:
            with self.subTest(text=text):
                with self.assertRaises(rp.Mismatch) as e:
                    self.decode(text)
                self.assertIn(want, str(e.exception))

    def test_a_type_the_reader_cannot_print_is_refused_with_its_line(self):
        with self.assertRaises(ts.ThriftError) as e:
            sample_readers("struct Sample {\n 1: i32 a\n 2: list<i32> b }")
        self.assertIn("f.thrift:3: field b has type list<i32>", str(e.exception))

    def test_the_printed_line(self):
        pairs = rp.decode(bottle('3 0.123456789 16 [fail] "say \\"hi\\" now" -1'), sample_readers())
        self.assertEqual(rp.line((12, 1600000000.25), pairs, 3),
                         'envelope count=12 time=1600000000.250 | n=3 x=0.123 colour=CYAN ok=false '
                         'label="say \\"hi\\" now" big=-1')
        self.assertTrue(rp.line(None, pairs, 6).startswith("envelope none | n=3 x=0.123457 "))


class OptionsTest(unittest.TestCase):
    def test_stage_names_come_from_the_enum_in_any_case(self):
        parser, args = rp.arguments(["--stage", "final,early", "--stage", "Skipped"])
        readers = rp.struct_readers(ts.parse_file(args.thrift))
        self.assertEqual(rp.stage_filter(parser, args, readers), {"FINAL", "EARLY", "SKIPPED"})
        parser, args = rp.arguments([])
        self.assertIsNone(rp.stage_filter(parser, args, readers))

    def test_bad_options_are_usage_errors(self):
        readers = rp.struct_readers(ts.parse_file(rp.DEFAULT_THRIFT))
        for argv, want in [(["--stage", "LATE"], "LATE not a value of enum Stage"),
                           (["--count", "0"], "--count must be at least 1"),
                           (["--precision", "40"], "--precision must be between 0 and 17")]:
            with self.subTest(argv=argv):
                err = io.StringIO()
                with redirect_stderr(err), self.assertRaises(SystemExit) as e:
                    parser, args = rp.arguments(argv)
                    rp.stage_filter(parser, args, readers)
                self.assertEqual(e.exception.code, 2)
                self.assertIn(want, err.getvalue())

    def test_a_missing_thrift_file_is_named(self):
        err = io.StringIO()
        with redirect_stderr(err):
            self.assertEqual(rp.main(["--thrift", os.devnull + ".missing"]), 1)
        self.assertIn("cannot read the thrift file /dev/null.missing", err.getvalue())


if __name__ == "__main__":
    unittest.main()
