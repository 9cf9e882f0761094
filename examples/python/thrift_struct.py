"""The structs and enums of a thrift IDL file, as far as a reader of its Bottles needs them.

A small parser for the subset of thrift that `yarpidl_thrift` takes: `namespace`, `include`,
`typedef`, `const`, `enum`, `struct` (also `union`, `exception`) and `service` (skipped), with
`//`, `#` and `/* */` comments and `(key = "value")` annotations. It keeps, per struct, its
fields in declaration order (the order YARP's generated code writes them in, one Bottle value
each) with their ids and types, and per enum, its names and values (implicit values count on
from the previous one, from 0, as thrift numbers them).

Errors name the file and line: `ThriftError("proto/careful.thrift:12: ...")`.
"""

import re

BASE_TYPES = {"bool", "byte", "i8", "i16", "i32", "i64", "double", "string", "binary"}

_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<comment>//[^\n]*|\#[^\n]*|/\*.*?\*/)
  | (?P<string>"(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*')
  | (?P<number>[+-]?(?:0x[0-9A-Fa-f]+|\d+(?:\.\d*)?(?:[eE][+-]?\d+)?))
  | (?P<ident>[A-Za-z_][A-Za-z0-9_.]*)
  | (?P<punct>[{}()<>:;,=\[\]*])
    """,
    re.VERBOSE | re.DOTALL,
)


class ThriftError(Exception):
    """A thrift file this parser cannot read, with the file and line."""


class Field:
    """One field of a struct: its id, name and type as written, and where it is declared."""

    def __init__(self, fid, name, type_name, line):
        self.id = fid
        self.name = name
        self.type = type_name
        self.line = line


class Idl:
    """What a thrift file declares: structs (fields in order), enums (name -> value), typedefs."""

    def __init__(self, path):
        self.path = str(path)
        self.structs = {}
        self.enums = {}
        self.typedefs = {}

    def resolve(self, type_name):
        """The type a name stands for once typedefs are followed (at most 32 deep)."""
        for _ in range(32):
            if type_name not in self.typedefs:
                return type_name
            type_name = self.typedefs[type_name]
        raise ThriftError("%s: typedef %s refers to itself" % (self.path, type_name))

    def struct(self, name):
        """The fields of struct `name`, in declaration order."""
        if name not in self.structs:
            known = ", ".join(sorted(self.structs)) or "none"
            raise ThriftError("%s: no struct %s (structs: %s)" % (self.path, name, known))
        return self.structs[name]


def _tokens(text, path):
    pos, line, out = 0, 1, []
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ThriftError("%s:%d: unexpected character %r" % (path, line, text[pos]))
        kind = m.lastgroup
        if kind not in ("space", "comment"):
            out.append((kind, m.group(), line))
        line += m.group().count("\n")
        pos = m.end()
    return out


class _Parser:
    def __init__(self, text, path):
        self.path = str(path)
        self.toks = _tokens(text, path)
        self.i = 0

    def fail(self, what):
        line = self.toks[min(self.i, len(self.toks) - 1)][2] if self.toks else 1
        found = "end of file" if self.i >= len(self.toks) else repr(self.toks[self.i][1])
        raise ThriftError("%s:%d: %s, found %s" % (self.path, line, what, found))

    def peek(self):
        return self.toks[self.i][1] if self.i < len(self.toks) else None

    def kind(self):
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def line(self):
        return self.toks[self.i][2] if self.i < len(self.toks) else 0

    def take(self, kind=None, what=None):
        if self.i >= len(self.toks) or (kind and self.toks[self.i][0] != kind):
            self.fail("expected %s" % (what or kind))
        tok = self.toks[self.i][1]
        self.i += 1
        return tok

    def expect(self, text):
        if self.peek() != text:
            self.fail("expected %r" % text)
        self.i += 1

    def accept(self, text):
        if self.peek() == text:
            self.i += 1
            return True
        return False

    def separator(self):
        if self.peek() in (",", ";"):
            self.i += 1

    def skip_balanced(self, open_, close):
        """Skips from an opening bracket to its match."""
        self.expect(open_)
        depth = 1
        while depth:
            tok = self.take(what="%r" % close)
            depth += (tok == open_) - (tok == close)

    def annotations(self):
        if self.peek() == "(":
            self.skip_balanced("(", ")")

    def const_value(self):
        if self.peek() in ("[", "{"):
            self.skip_balanced(self.peek(), "]" if self.peek() == "[" else "}")
        else:
            self.i += 1

    def field_type(self):
        name = self.take("ident", "a type")
        if name in ("list", "set", "map"):
            self.expect("<")
            inner = [self.field_type()]
            while self.accept(","):
                inner.append(self.field_type())
            self.expect(">")
            name = "%s<%s>" % (name, ",".join(inner))
        self.annotations()
        return name

    def enum(self, idl):
        name = self.take("ident", "an enum name")
        values, nxt = {}, 0
        self.expect("{")
        while not self.accept("}"):
            line = self.line()
            key = self.take("ident", "an enum value name or '}'")
            if self.accept("="):
                tok = self.take("number", "an integer")
                try:
                    nxt = int(tok, 0)
                except ValueError:
                    raise ThriftError("%s:%d: %s = %s is not an integer" % (self.path, line, key, tok))
            if key in values:
                raise ThriftError("%s:%d: enum %s names %s twice" % (self.path, line, name, key))
            values[key] = nxt
            nxt += 1
            self.annotations()
            self.separator()
        self.annotations()
        idl.enums[name] = values

    def struct(self, idl):
        name = self.take("ident", "a struct name")
        self.accept("xsd_all")
        fields = []
        self.expect("{")
        while not self.accept("}"):
            line = self.line()
            fid = None
            if self.kind() == "number":
                fid = int(self.take("number"), 0)
                self.expect(":")
            self.accept("required") or self.accept("optional")
            ftype = self.field_type()
            fname = self.take("ident", "a field name")
            if any(f.name == fname for f in fields):
                raise ThriftError("%s:%d: struct %s has two fields named %s" % (self.path, line, name, fname))
            if fid is not None and any(f.id == fid for f in fields):
                raise ThriftError("%s:%d: struct %s has two fields with id %d" % (self.path, line, name, fid))
            if self.accept("="):
                self.const_value()
            self.annotations()
            self.separator()
            fields.append(Field(fid, fname, ftype, line))
        self.annotations()
        idl.structs[name] = fields

    def parse(self, idl):
        while self.i < len(self.toks):
            word = self.take("ident", "a declaration")
            if word == "namespace":
                self.i += 2
            elif word in ("include", "cpp_include"):
                self.take("string", "a file name")
            elif word == "typedef":
                target = self.field_type()
                idl.typedefs[self.take("ident", "a typedef name")] = target
                self.annotations()
                self.separator()
            elif word == "const":
                self.field_type()
                self.take("ident", "a constant name")
                self.expect("=")
                self.const_value()
                self.separator()
            elif word == "enum":
                self.enum(idl)
            elif word in ("struct", "union", "exception"):
                self.struct(idl)
            elif word in ("service", "senum"):
                while self.peek() not in ("{", None):
                    self.i += 1
                self.skip_balanced("{", "}")
                self.annotations()
            else:
                self.i -= 1
                self.fail("expected namespace, include, typedef, const, enum, struct or service")
        return idl


def parse_file(path):
    """Parses the thrift file at `path`; raises ThriftError (file and line) or OSError."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    return _Parser(text, path).parse(Idl(path))


def parse_text(text, path="<text>"):
    """Parses thrift source given as a string (`path` names it in errors)."""
    return _Parser(text, path).parse(Idl(path))
