"""A checked S7-SCL parse tree compiled once to Python source: one function per OB and FB.

Every variable lives where the S7 keeps it: DB fields and FB statics (the instance DB) in
bytearrays at the offsets the checker's layout gives (big-endian, word-aligned, BOOLs packed),
I/Q/M in their areas; elementary VAR_TEMP are Python locals, set to 0 at each call (on the CPU
they are whatever the L stack held: the program must write a TEMP before reading it). The
types come from the checker (``Checker.expr``), so every INT/DINT result is wrapped to 16/32
bits and every REAL rounded to single precision as the CPU computes them. Not compiled (a
``CompileError`` naming the line): FCs, multi-instances, VAR_IN_OUT, STRING, ANY, POINTER,
timers and counters.
"""

from __future__ import annotations

import re
from typing import NoReturn
from dataclasses import dataclass, field

from lark import Tree

from rig.plc.scl import types as T
from rig.plc.scl.check import Block, Checker, _line
from rig.plc.scl.compile_expr import ExprCompiler
from rig.plc.scl.types import ArrayType, FbInstance, StructType, Var

FMT = {"INT": "h", "WORD": "H", "DINT": "i", "DWORD": "I", "TIME": "i", "REAL": "f", "S5TIME": "H",
       "DATE": "H", "TOD": "I"}
WIDTH = {"BYTE": 8, "CHAR": 8, "WORD": 16, "DWORD": 32, "BOOL": 1}
AREAS = {"I": "_IN", "PI": "_IN", "Q": "_OUT", "PQ": "_OUT", "M": "_M"}


class CompileError(Exception):
    def __init__(self, line: int, message: str):
        super().__init__(f"{line}: {message}")
        self.line = line
        self.message = message


@dataclass
class Place:
    kind: str  # local | mem (a byte/word/... at buf[off]) | bit (buf[off] bit) | dbit (bit address off)
    type: object
    ref: str = ""  # the local's name, or the buffer
    off: str = "0"
    bit: int = 0
    what: str = ""


@dataclass
class Compiled:
    filename: str
    source: str
    line_map: list[int]  # generated line (1-based index - 1) -> SCL line
    db_sizes: dict[str, int] = field(default_factory=dict)
    db_init: dict[str, list[tuple[Var, list]]] = field(default_factory=dict)  # declared values
    db_begin: list[str] = field(default_factory=list)  # the DBs with a BEGIN part (a function _init_DBn)
    blocks: dict[str, str] = field(default_factory=dict)  # block name -> kind


def pyname(name: str) -> str:
    return re.sub(r"\W", "_", name.strip('"')).upper()


def literal(value, typ) -> str:
    if typ == "BOOL":
        return "True" if value else "False"
    if typ == "REAL":
        return repr(float(value))
    if typ == "INT":
        return str(T_wrap(int(value), 16))
    if typ in ("DINT", "TIME"):
        return str(T_wrap(int(value), 32))
    if typ in WIDTH:
        return str(int(value) & ((1 << WIDTH[str(typ)]) - 1))
    return repr(value)


def T_wrap(x: int, bits: int) -> int:  # noqa: N802 - a type's wrap, like the runtime's w16/w32
    half = 1 << (bits - 1)
    return ((x + half) & ((1 << bits) - 1)) - half


def time_ms(text: str) -> int:
    body = text.split("#", 1)[1].replace("_", "").upper()
    sign = -1 if body.startswith("-") else 1
    ms = 0.0
    for num, unit in re.findall(r"(\d+(?:\.\d+)?)(MS|D|H|M|S)", body.lstrip("-")):
        ms += float(num) * {"D": 86400000, "H": 3600000, "M": 60000, "S": 1000, "MS": 1}[unit]
    return sign * int(ms)


class Compiler(ExprCompiler):
    def __init__(self, chk: Checker, filename: str):
        self.chk = chk
        self.filename = filename
        self.lines: list[str] = []
        self.map: list[int] = []
        self.depth = 0
        self.block: Block | None = None
        self.loops: list[str] = []
        self.temp_n = 0
        self.temp_offsets: dict[str, tuple[int, int]] = {}
        self.fb_sections: dict[str, list[Tree]] = {}  # an FB's parameter and static sections

    # ------------------------------------------------------------------ output
    def emit(self, text: str, line: int) -> None:
        for part in text.split("\n"):
            self.lines.append("    " * self.depth + part)
            self.map.append(line)

    def fail(self, node, message: str) -> NoReturn:
        raise CompileError(_line(node, self.block.line if self.block else 0), message)

    # ------------------------------------------------------------------ program
    def program(self, tree: Tree) -> Compiled:
        out = Compiled(self.filename, "", [])
        self.emit("# generated from " + self.filename, 0)
        for node in (c for c in tree.children if isinstance(c, Tree) and c.data != "attributes"):
            name = self.chk.block_name(node)
            block = self.chk.blocks[name]
            self.block = self.chk.block = block
            out.blocks[name] = block.kind
            if block.kind == "DB":
                out.db_sizes[name] = block.size or 0
                out.db_init[name] = self.inits_of_db(node, block)
                assigns = [a for a in node.children if isinstance(a, Tree) and a.data == "db_assign"]
                if assigns:
                    out.db_begin.append(name)
                    self.emit(f"def _init_{pyname(name)}():", block.line)
                    self.depth += 1
                    for a in assigns:
                        target, expr = a.children
                        code, typ = self.expr(expr)
                        self.store(self.db_field_place(block, target), code, typ, _line(target))
                    self.depth -= 1
            elif block.kind in ("OB", "FB"):
                self.code_block(node, block)
            elif block.kind == "FC":
                self.fail(node.children[0], f"FUNCTION {name}: the interpreter runs no FCs")
        out.source = "\n".join(self.lines) + "\n"
        out.line_map = self.map
        return out

    def inits_of_db(self, node: Tree, block: Block) -> list[tuple[Var, list]]:
        if block.instance_of:
            fb = self.chk.blocks[block.instance_of]
            return self.declared_values(self.fb_sections.get(fb.name, []), fb.vars)
        struct = next((c for c in node.children if isinstance(c, Tree) and c.data == "struct_type"), None)
        return self.declared_values([struct] if struct is not None else [], block.struct.fields if block.struct else {})

    def declared_values(self, sections: list, scope: dict[str, Var]) -> list[tuple[Var, list]]:
        found: list[tuple[Var, list]] = []
        for sec in sections:
            for d in sec.children:
                if not (isinstance(d, Tree) and d.data == "decl"):
                    continue
                init = next((c for c in d.children if isinstance(c, Tree) and c.data == "init"), None)
                if init is None:
                    continue
                values: list = []
                for item in init.children:
                    if item.data == "repeat_init":
                        count, inner = item.children
                        values += [self.const_of(e.children[0]) for e in inner.children] * int(str(count))
                    else:
                        values.append(self.const_of(item.children[0]))
                for n in (c for c in d.children if isinstance(c, Tree) and c.data == "decl_name"):
                    found.append((scope[str(n.children[0]).upper()], values))
        return found

    def const_of(self, node):
        v = self.chk.expr(node)
        if v is None or v.const is None:
            raise CompileError(_line(node, 0), "an initial value the interpreter cannot evaluate")
        return time_ms(v.const) if v.type == "TIME" and isinstance(v.const, str) else v.const

    def code_block(self, node: Tree, block: Block) -> None:
        fb = block.kind == "FB"
        for v in block.vars.values():
            if v.section == "VAR_IN_OUT" or isinstance(v.type, FbInstance) or (
                    isinstance(v.type, str) and v.type in ("STRING", "ANY", "POINTER", "TIMER", "COUNTER")):
                raise CompileError(v.line, f"{v.name} ({T.type_name(v.type)}, {v.section}): not supported by the "
                                           f"interpreter")
        if fb:  # the FB's sections, for its instance DBs' declared values
            self.fb_sections[block.name] = [c for c in node.children if isinstance(c, Tree) and c.data == "var_section"
                                            and str(c.children[0].children[0]).upper() != "VAR_TEMP"]
        self.emit(f"def {pyname(block.name)}({'I_' if fb else ''}):", block.line)
        self.depth += 1
        temps = [v for v in block.vars.values() if v.section == "VAR_TEMP"]
        aggregate = [Var(v.name, v.type, v.section, v.line) for v in temps if not isinstance(v.type, str)]
        self.temp_offsets = {}
        if aggregate:
            size = T.layout(aggregate)
            self.temp_offsets = {v.name.upper(): v.offset for v in aggregate}
            self.emit(f"_L = bytearray({size})", block.line)
        for v in temps:
            if isinstance(v.type, str):
                self.emit(f"v_{v.name.upper()} = {'False' if v.type == 'BOOL' else '0.0' if v.type == 'REAL' else '0'}",
                          v.line)
        code = next(c for c in node.children if isinstance(c, Tree) and c.data == "code")
        self.stmts(code.children[0])
        self.emit("return", block.line)
        self.depth -= 1

    # ------------------------------------------------------------------ statements
    def stmts(self, node: Tree) -> None:
        start = len(self.lines)
        for s in node.children:
            self.statement(s)
        if len(self.lines) == start:
            self.emit("pass", _line(node, 0))

    def statement(self, s: Tree) -> None:
        kind = s.data
        line = _line(s)
        if kind == "assign":
            target, expr = s.children
            code, typ = self.expr(expr)
            self.store(self.place(target, write=True), code, typ, _line(target, line))
        elif kind == "call_stmt":
            self.call_stmt(s.children[0])
        elif kind == "if_stmt":
            self.emit(f"if {self.cond(s.children[1])}:", _line(s.children[0]))
            self.body(s.children[2])
            for c in s.children[3:]:
                if c.data == "elsif":
                    self.emit(f"elif {self.cond(c.children[0])}:", _line(c))
                    self.body(c.children[1])
                else:
                    self.emit("else:", _line(c, line))
                    self.body(c.children[0])
        elif kind == "case_stmt":
            self.case(s)
        elif kind == "for_stmt":
            self.for_loop(s)
        elif kind == "while_stmt":
            self.emit(f"while {self.cond(s.children[1])}:", _line(s.children[0]))
            self.loop_guard(_line(s.children[0]))
            self.loop_body(s.children[2], "WHILE")
        elif kind == "repeat_stmt":
            self.emit("while True:", _line(s.children[0]))
            self.loop_guard(_line(s.children[0]))
            self.loop_body(s.children[1], "REPEAT")
            self.depth += 1
            self.emit(f"if {self.cond(s.children[2])}:", _line(s.children[2], _line(s.children[0])))
            self.depth += 1
            self.emit("break", _line(s.children[2], _line(s.children[0])))
            self.depth -= 2
        elif kind == "exit_stmt":
            self.emit("break", _line(s.children[0]))
        elif kind == "continue_stmt":
            if self.loops and self.loops[-1] == "REPEAT":
                self.fail(s.children[0], "CONTINUE inside REPEAT: not supported by the interpreter")
            self.emit("continue", _line(s.children[0]))
        elif kind == "return_stmt":
            self.emit("return", line)
        elif kind == "empty_stmt":
            pass
        else:
            raise AssertionError(kind)

    def loop_guard(self, line: int) -> None:
        """A WHILE/REPEAT that never ends: the CPU's scan-cycle monitoring stops it (STOP here)."""
        self.depth += 1
        self.emit("_cpu.loop_iterations += 1", line)
        self.emit("if _cpu.loop_iterations > _cpu.LOOP_LIMIT: _runaway()", line)
        self.depth -= 1

    def body(self, node: Tree) -> None:
        self.depth += 1
        self.stmts(node)
        self.depth -= 1

    def loop_body(self, node: Tree, kind: str) -> None:
        self.loops.append(kind)
        try:
            self.body(node)
        finally:
            self.loops.pop()

    def cond(self, node) -> str:
        code, typ = self.expr(node)
        return code

    def fresh(self) -> str:
        self.temp_n += 1
        return f"_t{self.temp_n}"

    def case(self, s: Tree) -> None:
        line = _line(s.children[0])
        sel, _ = self.expr(s.children[1])
        var = self.fresh()
        self.emit(f"{var} = {sel}", line)
        first = True
        groups: list[tuple[list[str], list]] = []
        for item in s.children[2:]:
            if item.data == "case_labels":
                tests = []
                for label in item.children:
                    values = [self.chk.label_value(v) for v in label.children]
                    if len(values) == 1:
                        tests.append(f"{var} == {values[0]}")
                    else:
                        tests.append(f"{values[0]} <= {var} <= {values[-1]}")
                if groups and not groups[-1][1]:
                    groups[-1][0].extend(tests)  # labels in a row: one branch
                else:
                    groups.append((tests, []))
            elif item.data == "case_else":
                groups.append((["else"], list(item.children[-1].children)))
            else:
                groups[-1][1].append(item)
        for tests, body in groups:
            if tests == ["else"]:
                self.emit("else:" if not first else "if True:", line)
            else:
                self.emit(f"{'if' if first else 'elif'} {' or '.join(tests)}:", line)
            first = False
            self.depth += 1
            for st in body:
                self.statement(st)
            if not body:
                self.emit("pass", line)
            self.depth -= 1

    def for_loop(self, s: Tree) -> None:
        line = _line(s.children[0])
        target = self.place(s.children[1], write=True)
        start, _ = self.expr(s.children[2])
        end, _ = self.expr(s.children[3])
        by = self.expr(s.children[4])[0] if len(s.children) > 6 else "1"
        k, e, b = self.fresh(), self.fresh(), self.fresh()
        self.emit(f"{e} = {end}", line)
        self.emit(f"{b} = {by}", line)
        self.emit(f"for {k} in range({start}, {e} + (1 if {b} > 0 else -1), {b}):", line)
        self.depth += 1
        self.store(target, k, "DINT" if target.type == "DINT" else "INT", line)
        self.depth -= 1
        self.loop_body(s.children[-1], "FOR")

    def store(self, place: Place, code: str, typ, line: int) -> None:
        code = self.implicit(code, typ, place.type)
        if place.kind == "local":
            self.emit(f"{place.ref} = {code}", line)
        elif place.kind == "bit":
            m = 1 << place.bit
            self.emit(f"{place.ref}[{place.off}] = ({place.ref}[{place.off}] | {m}) if ({code}) else "
                      f"({place.ref}[{place.off}] & {255 ^ m})", line)
        elif place.kind == "dbit":
            self.emit(f"_wbit({place.ref}, {place.off}, {code})", line)
        elif place.type in ("BYTE", "CHAR"):
            self.emit(f"{place.ref}[{place.off}] = {code}", line)
        else:
            self.emit(f"_p{FMT[str(place.type)]}({place.ref}, {place.off}, {code})", line)

    @staticmethod
    def implicit(code: str, src, dst) -> str:
        if src == dst:
            return code
        if dst == "REAL" and src == "DINT":
            return f"_f32(float({code}))"
        if dst == "REAL" and src == "INT":
            return f"float({code})"
        if src == "BOOL" and dst in ("BYTE", "WORD", "DWORD"):
            return f"int({code})"
        return code

    def call_stmt(self, node: Tree) -> None:
        target, *args = node.children
        head, *sel = target.children
        name = str(head).upper().strip('"')
        line = _line(head)
        if len(sel) == 1 and sel[0].data == "field":
            fb = self.chk.blocks[name]
            db = pyname(str(sel[0].children[0]))
            for a in args:
                tok, e = a.children
                var = fb.vars[str(tok).upper()]
                code, typ = self.expr(e)
                self.store(self.var_place(var, db, f"{db}.{var.name}"), code, typ, _line(tok))
            self.emit(f"{pyname(name)}({db})", line)
            return
        code, _ = self.call(node)
        self.emit(code, line)

    # ------------------------------------------------------------------ places
    def var_place(self, var: Var, buf: str, what: str) -> Place:
        byte, bit = var.offset
        if var.type == "BOOL":
            return Place("bit", "BOOL", buf, str(byte), bit, what)
        return Place("mem", var.type, buf, str(byte), 0, what)

    def place(self, node: Tree, write: bool = False) -> Place:
        head, *sel = node.children
        key = str(head).upper().strip('"')
        if getattr(head, "type", None) == "ABSADDR":
            m = T.ADDRESS.match(str(head))
            assert m is not None
            size = m.group("size").upper()
            typ = T.SIZE_TYPE[size]
            buf = AREAS[m.group("area").upper()]
            if typ == "BOOL":
                return Place("bit", "BOOL", buf, m.group("byte"), int(m.group("bit") or 0), str(head))
            return Place("mem", typ, buf, m.group("byte"), 0, str(head))
        block = self.block
        assert block is not None
        var = block.vars.get(key)
        if var is not None:
            if var.section == "CONST":
                self.fail(head, f"{head}: a CONST in an address")
            if var.section == "VAR_TEMP":
                if isinstance(var.type, str):
                    return Place("local", var.type, f"v_{key}", what=str(head))
                off = self.temp_offsets[key]
                base = Place("mem", var.type, "_L", str(off[0]), off[1], str(head))
            else:
                base = self.var_place(var, "I_", str(head))
                base.kind = "mem" if var.type != "BOOL" else "bit"
            return self.selectors(base, sel)
        other = self.chk.blocks.get(key)
        if other is None or other.kind != "DB":
            self.fail(head, f"{head}: not a variable or DB the interpreter knows")
        assert other is not None
        return self.db_field_place(other, None, sel, str(head))

    def db_field_place(self, db: Block, target: Tree | None, sel: list | None = None, what: str = "") -> Place:
        if target is not None:  # a DB's BEGIN assignment: the field by its name
            head, *sel = target.children
            var = self.chk.db_fields(db)[str(head).upper()]
            return self.selectors(self.var_place(var, pyname(db.name), f"{db.name}.{head}"), sel)
        assert sel is not None
        ftok = sel[0].children[0]
        buf = pyname(db.name)
        if getattr(ftok, "type", None) == "DBADDR":
            m = T.DB_ADDRESS.match(str(ftok))
            assert m is not None
            typ = T.SIZE_TYPE[m.group("size").upper()]
            if typ == "BOOL":
                return Place("bit", "BOOL", buf, m.group("byte"), int(m.group("bit") or 0), f"{what}.{ftok}")
            return Place("mem", typ, buf, m.group("byte"), 0, f"{what}.{ftok}")
        var = self.chk.db_fields(db)[str(ftok).upper()]
        return self.selectors(self.var_place(var, buf, f"{what}.{ftok}"), sel[1:])

    def selectors(self, p: Place, sel: list) -> Place:
        for s in sel:
            t = p.type
            if s.data == "field":
                if not isinstance(t, StructType):
                    raise CompileError(_line(s, 0), f"{p.what}: a field of {T.type_name(t)}")
                var = t.fields[str(s.children[0]).upper()]
                byte, bit = var.offset
                p = Place("bit" if var.type == "BOOL" else "mem", var.type, p.ref, f"{p.off} + {byte}", bit,
                          f"{p.what}.{s.children[0]}")
                continue
            assert isinstance(t, ArrayType)
            count = 1
            strides: list[int] = []
            for lo, hi in reversed(t.dims):
                strides.insert(0, count)
                count *= hi - lo + 1
            terms = []
            for e, (lo, hi), stride in zip(s.children, t.dims, strides):
                v = self.chk.expr(e)
                code, _ = self.expr(e)
                if v is not None and isinstance(v.const, int):
                    terms.append(str((v.const - lo) * stride))
                else:
                    terms.append(f"(_ck({code}, {lo}, {hi}, {p.what!r}) - {lo}) * {stride}" if stride != 1 else
                                 f"(_ck({code}, {lo}, {hi}, {p.what!r}) - {lo})")
            index = " + ".join(terms)
            elem = t.elem
            if elem == "BOOL":
                p = Place("dbit", "BOOL", p.ref, f"({p.off}) * 8 + {p.bit} + {index}", 0, f"{p.what}[...]")
            else:
                esize = T._size_align(elem)[0]
                p = Place("mem", elem, p.ref, f"{p.off} + ({index}) * {esize}", 0, f"{p.what}[...]")
        return p
