"""What STEP 7 V5.x would refuse in a parsed S7-SCL source, each as ``Problem(line, message)``.

Checked: undeclared names and fields; types without a conversion (INT := DINT, WORD compared
with INT, arithmetic on bit strings, a condition that is no BOOL); writing a VAR_INPUT, a CONST
or a peripheral input; calls of unknown blocks or functions, unknown, missing, repeated or
mistyped parameters; blocks used before the source declares them (STEP 7 compiles a source
in order); constant array indices and DB addresses outside what the source declares; EXIT
outside a loop; an OB without its 20 bytes of start information.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

from lark import Token, Tree

from rig.plc.scl import types as T
from rig.plc.scl.parser import parse
from rig.plc.scl.types import ArrayType, FbInstance, StructType, Var, type_name


@dataclass(frozen=True, order=True)
class Problem:
    line: int
    message: str


@dataclass
class Block:
    kind: str  # OB FB FC DB UDT
    name: str
    line: int
    order: int
    vars: dict[str, Var] = field(default_factory=dict)
    returns: object = None  # an FC's type
    struct: StructType | None = None  # a DB's or UDT's layout
    instance_of: str | None = None  # an instance DB's FB
    size: int | None = None  # a DB's size in bytes


@dataclass
class Value:
    type: object
    const: object = None  # the value, if STEP 7 knows it at compile time


def check_text(text: str, filename: str = "<scl>") -> list[Problem]:
    """Parse and check; a syntax error raises ``SclSyntaxError``."""
    return Checker().check(parse(text, filename))


def _u(tok) -> str:
    return str(tok).upper()


def _line(node, default: int | None = 0) -> int:
    if isinstance(node, Token):
        return node.line or default or 0
    if isinstance(node, Tree) and not node.meta.empty:
        return node.meta.line
    return default or 0


class Checker:
    def __init__(self) -> None:
        self.blocks: dict[str, Block] = {}
        self.problems: list[Problem] = []
        self.block: Block | None = None
        self.loops = 0

    def err(self, line: int | None, message: str) -> None:
        self.problems.append(Problem(line or 0, message))

    # ------------------------------------------------------------------ blocks
    def check(self, tree: Tree) -> list[Problem]:
        blocks = [c for c in tree.children if isinstance(c, Tree) and c.data != "attributes"]
        for order, node in enumerate(blocks):
            self.declare(node, order)
        for node in blocks:
            self.block = self.blocks[self.block_name(node)]
            if node.data in ("organization_block", "function_block", "function"):
                self.code(next(c for c in node.children if isinstance(c, Tree) and c.data == "code"))
            elif node.data == "data_block":
                for a in node.children:
                    if isinstance(a, Tree) and a.data == "db_assign":
                        self.db_assign(a)
        return sorted(set(self.problems))

    @staticmethod
    def block_name(node: Tree) -> str:
        return _u(node.children[0].children[0]).strip('"')

    def declare(self, node: Tree, order: int) -> None:
        kind = {"organization_block": "OB", "function_block": "FB", "function": "FC", "data_block": "DB",
                "udt": "UDT"}[node.data]
        name = self.block_name(node)
        line = _line(node.children[0])
        if name in self.blocks:
            self.err(line, f"block {name} is declared twice (also at line {self.blocks[name].line})")
        block = Block(kind, name, line, order)
        self.blocks[name] = block
        self.block = block
        for c in node.children[1:]:
            if not isinstance(c, Tree):
                continue
            if c.data == "var_section":
                section = _u(c.children[0].children[0])
                for d in c.children[1:]:
                    self.decl(d, section, block.vars)
            elif c.data == "const_section":
                for d in c.children:
                    self.const_decl(d, block.vars)
            elif c.data == "return_type":
                t = c.children[0]
                block.returns = "VOID" if isinstance(t, Token) else self.type_of(t)
            elif c.data == "struct_type" and kind in ("DB", "UDT"):
                block.struct = self.struct_of(c)
                block.size = block.struct.size
            elif c.data == "block_name" and kind == "DB":
                self.db_of_block(block, c)
        if kind == "OB":
            self.ob_temp(block)
        if kind == "FB":
            self.instance_size(name)

    def db_of_block(self, block: Block, node: Tree) -> None:
        target = _u(node.children[0]).strip('"')
        other = self.blocks.get(target)
        line = _line(node.children[0])
        if other is None or other.kind not in ("FB", "UDT"):
            self.err(line, f"DATA_BLOCK {block.name} {target}: STEP 7 expects STRUCT, a UDT or an FB declared "
                           f"before it; {target} is {'a ' + other.kind if other else 'not declared'}")
            return
        if other.kind == "FB":
            block.instance_of = target
            block.size = self.instance_size(target)
        else:
            block.struct, block.size = other.struct, other.struct.size if other.struct else 0

    def instance_size(self, fb: str) -> int:
        block = self.blocks[fb]
        order = ("VAR_INPUT", "VAR_OUTPUT", "VAR_IN_OUT", "VAR")
        variables = sorted((v for v in block.vars.values() if v.section in order),
                           key=lambda v: (order.index(v.section), v.line))
        return T.layout(variables, instance_of=lambda n: self.instance_size(n) if n in self.blocks else 0)

    def ob_temp(self, block: Block) -> None:
        temps = [v for v in block.vars.values() if v.section == "VAR_TEMP"]
        size = T.layout([Var(v.name, v.type, v.section, v.line) for v in temps]) if temps else 0
        if size < 20:
            self.err(temps[0].line if temps else block.line, f"{block.name}: STEP 7 expects an OB to declare at least 20 bytes of VAR_TEMP "
                                 f"for its start information (e.g. info : ARRAY[0..19] OF BYTE); it has {size}")

    # ------------------------------------------------------------------ declarations
    def decl(self, node: Tree, section: str, into: dict[str, Var]) -> None:
        names = [c for c in node.children if isinstance(c, Tree) and c.data == "decl_name"]
        rest = [c for c in node.children if not (isinstance(c, Tree) and c.data == "decl_name")]
        typ = self.type_of(rest[0])
        for n in names:
            tok = n.children[0]
            key = _u(tok)
            if key in into:
                self.err(_line(tok), f"{tok} is declared twice (also at line {into[key].line})")
            into[key] = Var(str(tok), typ, section, _line(tok))
        if len(rest) > 1 and isinstance(rest[1], Tree) and rest[1].data == "init":
            for item in rest[1].children:
                if item.data == "repeat_init":
                    continue
                v = self.expr(item.children[0])  # init_item wraps the value's expression
                elem = typ.elem if isinstance(typ, ArrayType) else typ
                if v and not T.implicit(v.type, elem):
                    self.err(_line(item, _line(names[0].children[0])),
                             f"initial value of type {type_name(v.type)} for {names[0].children[0]} "
                             f"({type_name(elem)}): STEP 7 expects a {type_name(elem)} constant")

    def const_decl(self, node: Tree, into: dict[str, Var]) -> None:
        tok, expr = node.children
        v = self.expr(expr)
        if v is not None and v.const is None:
            self.err(_line(tok), f"CONST {tok}: STEP 7 expects a constant value")
        key = _u(tok)
        if key in into:
            self.err(_line(tok), f"{tok} is declared twice (also at line {into[key].line})")
        into[key] = Var(str(tok), v.type if v else "INT", "CONST", _line(tok), v.const if v else None)

    def type_of(self, node) -> object:
        if node.data == "elem_type":
            name = _u(node.children[0])
            return T.ALIASES.get(name, name)
        if node.data == "string_type":
            if node.children:
                v = self.expr(node.children[0])
                return f"STRING[{v.const}]" if v and isinstance(v.const, int) else "STRING"
            return "STRING"
        if node.data == "array_type":
            dims = []
            for r in node.children[:-1]:
                lo, hi = (self.expr(e) for e in r.children)
                if not (lo and hi and isinstance(lo.const, int) and isinstance(hi.const, int)) or lo.const > hi.const:
                    self.err(_line(r), "ARRAY bounds: STEP 7 expects constant integers lo..hi with lo <= hi")
                    dims.append((0, 0))
                else:
                    dims.append((lo.const, hi.const))
            return ArrayType(self.type_of(node.children[-1]), tuple(dims))
        if node.data == "struct_type":
            return self.struct_of(node)
        if node.data == "named_type":
            tok = node.children[0]
            name = _u(tok).strip('"')
            other = self.blocks.get(name)
            if other is not None and other.kind == "FB":
                return FbInstance(name)
            if other is not None and other.kind == "UDT" and other.struct is not None:
                return other.struct
            self.err(_line(tok), f"unknown type {tok}: STEP 7 expects an elementary type, ARRAY, STRUCT, or a UDT "
                               f"or FB declared before this block")
            return "ANY"
        raise AssertionError(node.data)

    def struct_of(self, node: Tree) -> StructType:
        fields: dict[str, Var] = {}
        for d in node.children:
            self.decl(d, "FIELD", fields)
        st = StructType(fields)
        st.size = T.layout(list(fields.values()), instance_of=lambda n: self.instance_size(n))
        return st

    # ------------------------------------------------------------------ statements
    def code(self, node: Tree) -> None:
        self.stmts(node.children[0])

    def stmts(self, node: Tree) -> None:
        for s in node.children:
            self.statement(s)

    def statement(self, s: Tree) -> None:
        kind = s.data
        if kind == "assign":
            self.assign(*s.children)
        elif kind == "call_stmt":
            self.call(s.children[0], statement=True)
        elif kind == "if_stmt":
            self.condition(s.children[1], "IF", _line(s.children[0]))
            self.stmts(s.children[2])
            for c in s.children[3:]:
                if c.data == "elsif":
                    self.condition(c.children[0], "ELSIF", _line(c))
                    self.stmts(c.children[1])
                else:
                    self.stmts(c.children[0])
        elif kind == "case_stmt":
            self.case(s)
        elif kind == "for_stmt":
            self.for_loop(s)
        elif kind == "while_stmt":
            self.condition(s.children[1], "WHILE", _line(s.children[0]))
            self.loop(s.children[2])
        elif kind == "repeat_stmt":
            self.loop(s.children[1])
            self.condition(s.children[2], "UNTIL", _line(s.children[2], _line(s.children[0])))
        elif kind in ("exit_stmt", "continue_stmt"):
            if not self.loops:
                word = "EXIT" if kind == "exit_stmt" else "CONTINUE"
                self.err(_line(s.children[0]), f"{word} outside a loop: STEP 7 expects it inside FOR, WHILE or REPEAT")
        elif kind in ("return_stmt", "empty_stmt"):
            pass
        else:  # a lone case label outside CASE cannot parse; anything else is a grammar change
            raise AssertionError(kind)

    def loop(self, body: Tree) -> None:
        self.loops += 1
        try:
            self.stmts(body)
        finally:
            self.loops -= 1

    def condition(self, expr, word: str, line: int | None) -> None:
        v = self.expr(expr)
        if v is not None and v.type != "BOOL":
            self.err(_line(expr, line), f"{word} condition of type {type_name(v.type)}: STEP 7 expects a BOOL "
                                        f"expression (compare it, e.g. <> 0)")

    def case(self, s: Tree) -> None:
        line = _line(s.children[0])
        sel = self.expr(s.children[1])
        if sel is not None and sel.type not in T.INTS:
            self.err(_line(s.children[1], line), f"CASE selector of type {type_name(sel.type)}: STEP 7 expects INT")
        seen: dict[int, int] = {}
        labelled = False
        for item in s.children[2:]:
            if item.data == "case_labels":
                labelled = True
                for label in item.children:
                    values = [self.label_value(v) for v in label.children]
                    if any(v is None for v in values):
                        self.err(_line(label, line), "CASE label: STEP 7 expects an integer constant")
                        continue
                    lo, hi = int(values[0] or 0), int(values[-1] or 0)
                    for v in range(lo, hi + 1) if hi - lo < 100000 else ():
                        if v in seen:
                            self.err(_line(label, line), f"CASE label {v} appears twice (also at line {seen[v]})")
                            break
                        seen[v] = _line(label, line)
            elif item.data == "case_else":
                self.stmts(item.children[-1])
            else:
                if not labelled:
                    self.err(_line(item, line), "a statement before the first CASE label: STEP 7 expects 'value :'")
                self.statement(item)

    def label_value(self, node) -> int | None:
        if isinstance(node, Token):
            v = self.literal(node)
            return v.const if isinstance(v.const, int) else None
        if node.data == "neg_label":
            return -int(str(node.children[1]).replace("_", ""))
        if node.data == "const_label":
            var = self.block.vars.get(_u(node.children[0])) if self.block else None
            if var is None or var.section != "CONST" or not isinstance(var.value, int):
                return None
            return var.value
        return None

    def for_loop(self, s: Tree) -> None:
        line = _line(s.children[0])
        target = s.children[1]
        var = self.designator(target, write=True)
        if var is not None and var.type not in T.INTS:
            self.err(_line(target, line), f"FOR variable of type {type_name(var.type)}: STEP 7 expects INT or DINT")
        for e in s.children[2:-1]:
            v = self.expr(e)
            if v is not None and v.type not in T.INTS:
                self.err(_line(e, line), f"FOR bound of type {type_name(v.type)}: STEP 7 expects INT or DINT")
        self.loop(s.children[-1])

    def assign(self, target: Tree, expr) -> None:
        t = self.designator(target, write=True)
        v = self.expr(expr)
        if t is None or v is None:
            return
        self.compatible(v, t.type, _line(target), f"{self.text(target)} := ")

    def db_assign(self, node: Tree) -> None:
        target, expr = node.children
        t = self.designator(target, write=True, in_db=self.block)
        v = self.expr(expr)
        if t is not None and v is not None:
            self.compatible(v, t.type, _line(target), f"{self.text(target)} := ")

    def compatible(self, v: Value, dst: object, line: int | None, what: str) -> None:
        if T.implicit(v.type, dst):
            return
        src, dsts = type_name(v.type), type_name(dst)
        hint = ""
        conv = f"{src}_TO_{dsts}"
        if T.conversion(conv):
            hint = f" (write {conv}(...))"
        elif v.type in T.NUMS and dst == "BOOL" and v.const is not None:
            hint = " (a BOOL literal is TRUE or FALSE)"
        elif v.type in T.NUMS and dst in T.BITS and v.const is not None:
            hint = f" (a {dsts} literal is {'W' if dst == 'WORD' else 'DW' if dst == 'DWORD' else 'B'}#16#...)"
        self.err(line, f"{what}{src}: STEP 7 expects {dsts} and converts {src} to it only with a conversion "
                       f"function{hint}")

    # ------------------------------------------------------------------ names
    @staticmethod
    def text(node) -> str:
        if isinstance(node, Token):
            return str(node)
        parts = []
        for c in node.children:
            if isinstance(c, Token):
                parts.append(str(c))
            elif c.data == "field":
                parts.append("." + str(c.children[0]))
            elif c.data == "index":
                parts.append("[...]")
        return "".join(parts)

    def global_block(self, name: str, line: int) -> Block | None:
        """A block of this source; refused if it comes later in the source than the one using it."""
        b = self.blocks.get(name)
        if b is not None and self.block is not None and b.order > self.block.order:
            self.err(line, f"{name} is declared at line {b.line}, after {self.block.name}: STEP 7 compiles a source "
                           f"in order and expects {name} before the block that uses it")
        return b

    def designator(self, node: Tree, write: bool = False, in_db: Block | None = None) -> Value | None:
        head, *sel = node.children
        key = _u(head).strip('"')
        line = _line(head)
        if getattr(head, 'type', None) == "ABSADDR":
            m = T.ADDRESS.match(str(head))
            assert m is not None
            area, size = m.group("area").upper(), m.group("size").upper()
            if (size in ("", "X")) != (m.group("bit") is not None) or (m.group("bit") and int(m.group("bit")) > 7):
                self.err(line, f"{head}: STEP 7 expects a bit address as byte.bit (bit 0..7) or a B/W/D address")
            if write and area == "PI":
                self.err(line, f"{head} := ...: a peripheral input cannot be written; STEP 7 expects PQ{size}...")
            if not write and area == "PQ":
                self.err(line, f"{head}: a peripheral output cannot be read on an S7-300; keep the value in a "
                               f"variable")
            if sel:
                self.err(line, f"{head}: an address has no fields or elements")
            return Value(T.SIZE_TYPE[size])
        scope = in_db.struct.fields if in_db is not None and in_db.struct else (self.block.vars if self.block else {})
        var = scope.get(key)
        if var is not None:
            if write and var.section == "CONST":
                self.err(line, f"{head} := ...: {head} is a CONST; STEP 7 expects a variable")
            elif write and var.section == "VAR_INPUT":
                owner = self.block.name if self.block else "its block"
                self.err(line, f"{head} := ...: {head} is a VAR_INPUT of {owner}; STEP 7 expects a "
                               f"variable (an input is only read)")
            return self.selectors(Value(var.type, var.value), sel, str(head))
        if self.block is not None and self.block.kind == "FC" and key == self.block.name and not sel:
            return Value(self.block.returns)  # the function's value
        block = self.global_block(key, line)
        if block is None or self.block is None:
            if key.startswith("DB") and key[2:].isdigit():
                if sel and isinstance(sel[0].children[0], Token) and getattr(sel[0].children[0], 'type', None) == "DBADDR":
                    return self.db_address(None, sel[0].children[0], sel[1:])  # a DB outside this source
            self.err(line, f"undeclared name {head}: STEP 7 expects a variable, constant or parameter of "
                           f"{self.block.name if self.block else 'this block'}, or a block declared before it")
            return None
        if block.kind != "DB":
            self.err(line, f"{head} is a{'n' if block.kind in ('OB', 'FB', 'FC') else ''} {block.kind}, "
                           f"not a value: STEP 7 expects a variable or a DB")
            return None
        if not sel or sel[0].data != "field":
            self.err(line, f"{head}: STEP 7 expects {head}.field or {head}.DBW<n> (a DB is no value)")
            return None
        ftok = cast(Token, sel[0].children[0])
        if ftok.type == "DBADDR":
            return self.db_address(block, ftok, sel[1:])
        fields = self.db_fields(block)
        var = fields.get(_u(ftok))
        if var is None:
            self.err(_line(ftok), f"{head}.{ftok}: {head} has no field {ftok}; STEP 7 expects one of its declared "
                                f"fields")
            return None
        return self.selectors(Value(var.type), sel[1:], f"{head}.{ftok}")

    def db_fields(self, block: Block) -> dict[str, Var]:
        if block.instance_of:
            fb = self.blocks[block.instance_of]
            return {k: v for k, v in fb.vars.items() if v.section in ("VAR_INPUT", "VAR_OUTPUT", "VAR_IN_OUT", "VAR")}
        return block.struct.fields if block.struct else {}

    def db_address(self, block: Block | None, tok: Token, rest: list) -> Value:
        m = T.DB_ADDRESS.match(str(tok))
        assert m is not None
        size, byte = m.group("size").upper(), int(m.group("byte"))
        if m.group("bit") is not None and int(m.group("bit")) > 7:
            self.err(_line(tok), f"{tok}: STEP 7 expects a bit number 0..7")
        if block is not None and block.size is not None and byte + T.SIZE_BYTES[size] > block.size:
            self.err(_line(tok), f"{block.name}.{tok}: {block.name} has {block.size} bytes (0..{block.size - 1}); "
                               f"STEP 7 expects an address inside it")
        if rest:
            self.err(_line(tok), f"{tok}: an address has no fields or elements")
        return Value(T.SIZE_TYPE[size])

    def selectors(self, v: Value, sel: list, what: str) -> Value | None:
        t = v.type
        for s in sel:
            if s.data == "field":
                tok = s.children[0]
                fields: dict[str, Var] | None = None
                if isinstance(t, StructType):
                    fields = t.fields
                elif isinstance(t, FbInstance):
                    fields = self.db_fields(Block("DB", "", 0, 0, instance_of=t.fb))
                if fields is None or _u(tok) not in fields:
                    self.err(_line(tok), f"{what}.{tok}: {what} ({type_name(t)}) has no field {tok}")
                    return None
                t = fields[_u(tok)].type
                what = f"{what}.{tok}"
                v = Value(t)
            else:
                if not isinstance(t, ArrayType):
                    self.err(_line(s), f"{what}[...]: {what} ({type_name(t)}) is no ARRAY")
                    return None
                if len(s.children) != len(t.dims):
                    self.err(_line(s), f"{what}: STEP 7 expects {len(t.dims)} index(es), not {len(s.children)}")
                for e, (lo, hi) in zip(s.children, t.dims):
                    iv = self.expr(e)
                    if iv is None:
                        continue
                    if iv.type not in T.INTS:
                        self.err(_line(e, _line(s)), f"{what}[...]: an index of type {type_name(iv.type)}; STEP 7 "
                                                     f"expects INT or DINT")
                    elif isinstance(iv.const, int) and not lo <= iv.const <= hi:
                        self.err(_line(e, _line(s)), f"{what}[{iv.const}]: outside {lo}..{hi}")
                t = t.elem
                what = f"{what}[...]"
                v = Value(t)
        return v

    # ------------------------------------------------------------------ expressions
    def expr(self, node) -> Value | None:
        if isinstance(node, Token):
            return self.literal(node)
        kind = node.data
        if kind == "literal":
            return self.literal(node.children[0])
        if kind == "designator":
            return self.designator(node)
        if kind == "call":
            return self.call(node)
        if kind == "unop":
            return self.unop(*node.children)
        if kind == "binop":
            return self.binop(*node.children)
        raise AssertionError(kind)

    def literal(self, tok: Token) -> Value:
        text = str(tok).replace("_", "").upper()
        kind = tok.type
        if kind in ("INT", "BASED_INT"):
            value = int(text.split("#")[1], int(text.split("#")[0])) if "#" in text else int(text)
            return Value("INT" if value <= 32767 else "DINT", value)
        if kind == "DINT_LIT":
            body = text[2:]
            sign = -1 if body.startswith("-") else 1
            body = body.lstrip("+-")
            return Value("DINT", sign * (int(body[3:], 16) if body.startswith("16#") else int(body)))
        if kind == "BIT_LIT":
            prefix, rest = text.split("#", 1)
            base, digits = rest.split("#") if "#" in rest else ("10", rest)
            typ = {"B": "BYTE", "W": "WORD", "DW": "DWORD"}.get(prefix, prefix)
            value = int(digits, int(base))
            if value >= 1 << {"BYTE": 8, "WORD": 16, "DWORD": 32}[typ]:
                self.err(_line(tok), f"{tok}: too large for a {typ}")
            return Value(typ, value)
        if kind == "REAL":
            return Value("REAL", float(text))
        if kind in ("TRUE", "FALSE"):
            return Value("BOOL", kind == "TRUE")
        if kind == "TIME_LIT":
            return Value("TIME", text)
        if kind == "S5TIME_LIT":
            return Value("S5TIME", text)
        if kind == "DATE_LIT":
            return Value("DATE", text)
        if kind == "TOD_LIT":
            return Value("TOD", text)
        if kind == "STRING":
            return Value("CHAR" if len(text) == 3 else "STRING", str(tok)[1:-1])
        raise AssertionError(kind)

    def unop(self, op: Token, operand) -> Value | None:
        v = self.expr(operand)
        if v is None:
            return None
        if op.type == "NOT":
            if v.type not in T.BITS:
                self.err(_line(op), f"NOT of {type_name(v.type)}: STEP 7 expects BOOL or a bit string")
                return None
            return Value(v.type, (not v.const) if isinstance(v.const, bool) else None)
        if v.type not in T.NUMS and v.type != "TIME":
            self.err(_line(op), f"'{op}' on {type_name(v.type)}: STEP 7 expects INT, DINT, REAL or TIME")
            return None
        const = -v.const if op.type == "MINUS" and isinstance(v.const, (int, float)) else v.const
        typ = v.type
        if typ == "DINT" and isinstance(const, int) and -32768 <= const <= 32767 and isinstance(operand, Tree) \
                and operand.data == "literal":
            typ = "INT"  # -32768 is an INT literal
        return Value(typ, const)

    def binop(self, left, op: Token, right) -> Value | None:
        a, b = self.expr(left), self.expr(right)
        if a is None or b is None:
            return None
        k = op.type
        at, bt = a.type, b.type
        names = f"{type_name(at)} {op} {type_name(bt)}"
        if k in ("AND", "AMP", "OR", "XOR"):
            w = T.wider(at, bt) if at in T.BITS and bt in T.BITS else None
            if w is None:
                bad = at if at not in T.BITS else bt
                self.err(_line(op), f"{names}: {op} needs BOOL or bit strings; {type_name(bad)} is none "
                                  f"(convert it, e.g. INT_TO_WORD, or compare it)")
                return None
            return Value(w, self.fold(k, a.const, b.const))
        if k in ("EQ", "NE", "LT", "GT", "LE", "GE"):
            ok = (at in T.NUMS and bt in T.NUMS) or (at == bt and at in ("TIME", "S5TIME", "DATE", "TOD", "DT", "CHAR")) \
                or (at in ("CHAR", "STRING") and bt in ("CHAR", "STRING"))
            if at in T.BITS and bt in T.BITS:
                ok = k in ("EQ", "NE") and T.wider(at, bt) is not None
                if not ok and k not in ("EQ", "NE"):
                    self.err(_line(op), f"{names}: STEP 7 compares bit strings only with = and <>")
                    return None
            if not ok:
                hint = ""
                if {at, bt} & set(T.BITS[1:]) and {at, bt} & set(T.INTS):
                    hint = " (convert one with WORD_TO_INT/INT_TO_WORD, or compare with a W#16#... literal)"
                self.err(_line(op), f"{names}: STEP 7 compares only values of one type class{hint}")
                return None
            return Value("BOOL")
        # arithmetic
        if k in ("MOD", "DIV"):
            if at in T.INTS and bt in T.INTS:
                return Value(T.wider(at, bt), self.fold(k, a.const, b.const))
            self.err(_line(op), f"{names}: {op} needs INT or DINT operands")
            return None
        if at in T.NUMS and bt in T.NUMS:
            if k == "POW":
                return Value("REAL")
            return Value(T.wider(at, bt), self.fold(k, a.const, b.const))
        if at == "TIME" and (bt == "TIME" and k in ("PLUS", "MINUS") or bt in T.INTS and k in ("STAR", "SLASH")):
            return Value("TIME")
        bad = next((t for t in (at, bt) if t in T.BITS), at if at not in T.NUMS else bt)
        what = "BOOL arithmetic" if bad == "BOOL" else f"arithmetic on {type_name(bad)}"
        self.err(_line(op), f"{names}: {what}; STEP 7 expects INT, DINT or REAL operands (convert it, e.g. "
                          f"WORD_TO_INT)" if bad in T.BITS else f"{names}: STEP 7 expects INT, DINT or REAL operands")
        return None

    @staticmethod
    def fold(kind: str, a, b):
        if not (isinstance(a, int) and isinstance(b, int)) or isinstance(a, bool) != isinstance(b, bool):
            return None
        try:
            return {"PLUS": lambda: a + b, "MINUS": lambda: a - b, "STAR": lambda: a * b,
                    "DIV": lambda: int(a / b), "SLASH": lambda: int(a / b), "MOD": lambda: a - int(a / b) * b,
                    "AND": lambda: a & b, "AMP": lambda: a & b, "OR": lambda: a | b, "XOR": lambda: a ^ b}[kind]()
        except (KeyError, ZeroDivisionError):
            return None

    # ------------------------------------------------------------------ calls
    def call(self, node: Tree, statement: bool = False) -> Value | None:
        target, *args = node.children
        head, *sel = target.children
        name = _u(head).strip('"')
        line = _line(head)
        if len(sel) == 1 and sel[0].data == "field":  # FBn.DBm(...): an FB with its instance DB
            return self.fb_call(name, _u(sel[0].children[0]), args, line)
        if sel:
            self.err(line, f"{self.text(target)}(...): STEP 7 expects a function, FBn.DBm or an FB instance here")
            return None
        local = self.block.vars.get(name) if self.block else None
        if local is not None:
            if isinstance(local.type, FbInstance):
                return self.fb_call(local.type.fb, None, args, line)
            self.err(line, f"{head}(...): {head} is a {type_name(local.type)} variable, not a block")
            return None
        if name in self.blocks:
            block = self.global_block(name, line)
            assert block is not None
            if block.kind == "FC":
                return self.fc_call(block, args, line)
            self.err(line, f"{head}(...): {head} is a{'n' if block.kind in ('OB', 'FB') else ''} {block.kind}; "
                           f"STEP 7 calls an FB with its instance DB (FBn.DBm(...)) and never calls an OB or DB")
            return None
        if T.standard_function(name):
            return self.standard_call(name, str(head), args, line)
        self.err(line, f"call of unknown block or function {head}: STEP 7 expects an FC or FB declared before "
                       f"{self.block.name if self.block else 'it'}, a standard function or a system function")
        return None

    def split_args(self, args: list, line: int) -> tuple[dict[str, tuple[Token, object]], list]:
        named: dict[str, tuple[Token, object]] = {}
        positional = []
        for a in args:
            if a.data == "named_arg":
                tok, e = a.children
                if _u(tok) in named:
                    self.err(_line(tok), f"parameter {tok} is given twice")
                named[_u(tok)] = (tok, e)
            else:
                positional.append(a.children[0])
        if named and positional:
            self.err(line, "STEP 7 expects every parameter by name once one is")
        return named, positional

    def fb_call(self, fb_name: str, db_name: str | None, args: list, line: int) -> Value | None:
        fb = self.global_block(fb_name, line)
        if fb is None or fb.kind != "FB":
            self.err(line, f"call of unknown block {fb_name}: STEP 7 expects an FB declared before "
                           f"{self.block.name if self.block else 'it'}")
            return None
        if db_name is not None:
            db = self.global_block(db_name, line)
            if db is None:
                self.err(line, f"{fb_name}.{db_name}: unknown instance DB {db_name}; STEP 7 expects "
                               f"DATA_BLOCK {db_name} {fb_name} before this block")
            elif db.instance_of != fb_name:
                self.err(line, f"{fb_name}.{db_name}: {db_name} is no instance DB of {fb_name}")
        named, positional = self.split_args(args, line)
        if positional:
            self.err(line, f"{fb_name}: STEP 7 expects an FB's parameters by name (Name := value)")
        for key, (tok, e) in named.items():
            var = fb.vars.get(key)
            v = self.expr(e)
            if var is None or var.section not in ("VAR_INPUT", "VAR_IN_OUT", "VAR_OUTPUT"):
                self.err(_line(tok), f"{fb_name} has no parameter {tok}; STEP 7 expects one of "
                                   f"{self.param_names(fb, ('VAR_INPUT', 'VAR_IN_OUT'))}")
                continue
            if var.section == "VAR_OUTPUT":
                self.err(_line(tok), f"{tok} is an output of {fb_name}: STEP 7 expects outputs read from the "
                                   f"instance after the call, not assigned in it")
                continue
            if v is not None:
                self.compatible(v, var.type, _line(tok), f"{fb_name} parameter {tok} := ")
        return None

    @staticmethod
    def param_names(block: Block, sections: tuple[str, ...]) -> str:
        names = [v.name for v in block.vars.values() if v.section in sections]
        return ", ".join(names) if names else "no parameter"

    def fc_call(self, fc: Block, args: list, line: int) -> Value | None:
        named, positional = self.split_args(args, line)
        params = [v for v in fc.vars.values() if v.section in ("VAR_INPUT", "VAR_OUTPUT", "VAR_IN_OUT")]
        if positional:
            if len(params) != 1 or len(positional) != 1:
                self.err(line, f"{fc.name}: STEP 7 expects its parameters by name (only a single parameter "
                               f"may be given without)")
            else:
                named = {_u(params[0].name): (Token("IDENT", params[0].name, line=line), positional[0])}
        for key, (tok, e) in named.items():
            var = fc.vars.get(key)
            if var is None or var not in params:
                self.err(_line(tok), f"{fc.name} has no parameter {tok}; STEP 7 expects "
                                   f"{self.param_names(fc, ('VAR_INPUT', 'VAR_OUTPUT', 'VAR_IN_OUT'))}")
                self.expr(e)
                continue
            if var.section == "VAR_INPUT":
                v = self.expr(e)
                if v is not None:
                    self.compatible(v, var.type, _line(tok), f"{fc.name} parameter {tok} := ")
            else:
                if not (isinstance(e, Tree) and e.data == "designator"):
                    self.err(_line(tok), f"{fc.name} parameter {tok} is an output: STEP 7 expects a variable")
                    continue
                v = self.designator(e, write=True)
                if v is not None and not T.implicit(var.type, v.type):
                    self.err(_line(tok), f"{fc.name} parameter {tok} ({type_name(var.type)}) into "
                                       f"{type_name(v.type)}: STEP 7 expects the same type")
        missing = [p.name for p in params if _u(p.name) not in named]
        if missing:
            self.err(line, f"{fc.name}: missing parameter(s) {', '.join(missing)}; STEP 7 expects every parameter "
                           f"of an FC in its call")
        return Value(fc.returns) if fc.returns != "VOID" else Value("VOID")

    def standard_call(self, name: str, shown: str, args: list, line: int) -> Value | None:
        named, positional = self.split_args(args, line)
        conv = T.conversion(name)
        if name in T.SFCS or name.startswith("SFC"):
            if name not in T.SFCS and name not in (sfc for sfc, _ in T.SFCS.values()):
                self.err(line, f"call of unknown system function {shown}: this checker knows "
                               f"{', '.join(f'{k} ({v[0]})' for k, v in T.SFCS.items())}")
                return None
            if args:
                self.err(line, f"{shown} takes no parameters; STEP 7 expects {shown}()")
            ret = next(r for k, (sfc, r) in T.SFCS.items() if name in (k, sfc))
            return Value(ret)
        if conv or name in ("ABS", "ROUND", "TRUNC") or name in T.MATH_REAL:
            arg = positional[0] if len(positional) == 1 and not named else (
                named["IN"][1] if set(named) == {"IN"} and not positional else None)
            if arg is None:
                self.err(line, f"{shown} takes one parameter: STEP 7 expects {shown}(value) or {shown}(IN := value)")
                for e in positional + [e for _, e in named.values()]:
                    self.expr(e)
                return None
            v = self.expr(arg)
            if v is None:
                return None
            if conv:
                src, dst = conv
                if not T.implicit(v.type, src):
                    self.err(line, f"{shown}({type_name(v.type)}): STEP 7 expects a {src} argument")
                return Value(dst)
            if name == "ABS":
                if v.type not in T.NUMS:
                    self.err(line, f"ABS({type_name(v.type)}): STEP 7 expects INT, DINT or REAL")
                    return None
                return Value(v.type, abs(v.const) if isinstance(v.const, (int, float)) else None)
            if v.type not in T.NUMS or (name in ("ROUND", "TRUNC") and v.type != "REAL"):
                self.err(line, f"{shown}({type_name(v.type)}): STEP 7 expects "
                               f"{'REAL' if name in ('ROUND', 'TRUNC') else 'INT, DINT or REAL'}")
                return None
            return Value("DINT" if name in ("ROUND", "TRUNC") else "REAL")
        if name in T.SHIFTS:
            if positional or set(named) != {"IN", "N"}:
                self.err(line, f"{shown}: STEP 7 expects {shown}(IN := bits, N := count)")
                for e in positional + [e for _, e in named.values()]:
                    self.expr(e)
                return None
            v, n = self.expr(named["IN"][1]), self.expr(named["N"][1])
            if v is not None and v.type not in T.BITS[1:]:
                self.err(_line(named["IN"][0]), f"{shown} IN of type {type_name(v.type)}: STEP 7 expects BYTE, WORD "
                                              f"or DWORD")
                return None
            if n is not None and n.type != "INT":
                self.err(_line(named["N"][0]), f"{shown} N of type {type_name(n.type)}: STEP 7 expects INT")
            return Value(v.type) if v is not None else None
        expected = {"LIMIT": ["MN", "IN", "MX"], "SEL": ["G", "IN0", "IN1"]}.get(name)
        if expected is None:  # MIN, MAX: IN1, IN2, ... (2 to 32)
            expected = [f"IN{i}" for i in range(1, max(len(named), 2) + 1)]
        if positional or sorted(named) != sorted(expected):
            self.err(line, f"{shown}: STEP 7 expects {shown}({', '.join(p + ' := ...' for p in expected)})")
            for e in positional + [e for _, e in named.values()]:
                self.expr(e)
            return None
        values = {k: self.expr(e) for k, (_, e) in named.items()}
        if name == "SEL":
            g = values.pop("G")
            if g is not None and g.type != "BOOL":
                self.err(_line(named["G"][0]), f"SEL G of type {type_name(g.type)}: STEP 7 expects BOOL")
        result: object = None
        for k, v in values.items():
            if v is None:
                return None
            w = v.type if result is None else T.wider(result, v.type)  # type: ignore[arg-type]
            if w is None:
                self.err(_line(named[k][0]), f"{shown} {k} of type {type_name(v.type)} with {type_name(result)}: "
                                           f"STEP 7 expects parameters of one type")
                return None
            result = w
        return Value(result)
