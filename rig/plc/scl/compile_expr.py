"""Expressions and standard-function calls of the SCL compiler (``rig.plc.scl.compile``): each
is Python source with the type the checker gives it, its value already what the CPU holds
(INT/DINT wrapped, REAL single precision, bit strings unsigned)."""

from __future__ import annotations

from lark import Token, Tree

from rig.plc.scl import types as T
from rig.plc.scl.check import _line

WIDTH = {"BYTE": 8, "CHAR": 8, "WORD": 16, "DWORD": 32, "BOOL": 1}
MASK = {"BYTE": 0xFF, "CHAR": 0xFF, "WORD": 0xFFFF, "DWORD": 0xFFFFFFFF}
WRAP = {"INT": "_w16", "DINT": "_w32", "TIME": "_w32"}

# conversion function -> Python template ({} is the argument)
CONVERT = {
    "INT_TO_DINT": "{}", "DINT_TO_INT": "_w16({})", "INT_TO_REAL": "float({})", "DINT_TO_REAL": "_f32(float({}))",
    "REAL_TO_INT": "_real_to_int({})", "REAL_TO_DINT": "_real_to_dint({})",
    "INT_TO_WORD": "({} & 65535)", "WORD_TO_INT": "_w16({})", "DINT_TO_DWORD": "({} & 4294967295)",
    "DWORD_TO_DINT": "_w32({})", "DWORD_TO_REAL": "_dword_to_real({})", "REAL_TO_DWORD": "_real_to_dword({})",
    "BOOL_TO_BYTE": "int({})", "BOOL_TO_WORD": "int({})", "BOOL_TO_DWORD": "int({})", "BYTE_TO_WORD": "{}",
    "BYTE_TO_DWORD": "{}", "WORD_TO_DWORD": "{}", "BYTE_TO_BOOL": "({} & 1 != 0)", "WORD_TO_BOOL": "({} & 1 != 0)",
    "DWORD_TO_BOOL": "({} & 1 != 0)", "WORD_TO_BYTE": "({} & 255)", "DWORD_TO_BYTE": "({} & 255)",
    "DWORD_TO_WORD": "({} & 65535)", "BYTE_TO_CHAR": "{}", "CHAR_TO_BYTE": "{}", "CHAR_TO_INT": "{}",
    "INT_TO_CHAR": "({} & 255)", "DINT_TO_TIME": "{}", "TIME_TO_DINT": "{}", "DINT_TO_TOD": "({} & 4294967295)",
    "TOD_TO_DINT": "_w32({})", "DINT_TO_DATE": "({} & 65535)", "DATE_TO_DINT": "{}",
    "WORD_TO_BLOCK_DB": "{}", "BLOCK_DB_TO_WORD": "{}",
}
BINOP = {"PLUS": "+", "MINUS": "-", "STAR": "*", "EQ": "==", "NE": "!=", "LT": "<", "GT": ">", "LE": "<=",
         "GE": ">=", "AND": "&", "AMP": "&", "OR": "|", "XOR": "^"}


class ExprCompiler:
    """Mixed into ``Compiler``: needs ``chk``, ``place``, ``read``, ``fail``."""

    def typed(self, node):
        v = self.chk.expr(node)  # type: ignore[attr-defined]
        if v is None:
            self.fail(node, "an expression the checker refuses")  # type: ignore[attr-defined]
        return v

    def expr(self, node) -> tuple[str, object]:
        from rig.plc.scl.compile import literal, time_ms

        v = self.typed(node)
        typ = v.type
        if isinstance(v.const, (bool, int, float)) and typ in ("BOOL", "INT", "DINT", "REAL", "BYTE", "WORD", "DWORD",
                                                                "CHAR"):
            return literal(v.const, typ), typ
        if typ == "TIME" and isinstance(v.const, str):
            return literal(time_ms(v.const), "TIME"), typ
        if isinstance(node, Token):
            self.fail(node, f"a literal of type {T.type_name(typ)}: not supported by the interpreter")  # type: ignore[attr-defined]
        kind = node.data
        if kind == "literal":
            return self.expr(node.children[0])
        if kind == "designator":
            return self.read(self.place(node)), typ  # type: ignore[attr-defined]
        if kind == "call":
            return self.call(node)
        if kind == "unop":
            op, operand = node.children
            code, t = self.expr(operand)
            assert isinstance(op, Token)
            if op.type == "NOT":
                return (f"(not {code})" if t == "BOOL" else f"({code} ^ {MASK[str(t)]})"), typ
            if op.type == "PLUS":
                return code, typ
            return (f"(-{code})" if typ == "REAL" else f"{WRAP[str(typ)]}(-{code})"), typ
        if kind == "binop":
            return self.binop(node, typ), typ
        raise AssertionError(kind)

    def as_type(self, code: str, src, dst) -> str:
        if dst == "REAL" and src != "REAL":
            return f"_f32(float({code}))" if src == "DINT" else f"float({code})"
        return code

    def binop(self, node: Tree, typ) -> str:
        left, op, right = node.children
        a, at = self.expr(left)
        b, bt = self.expr(right)
        assert isinstance(op, Token)
        k = op.type
        if k in ("EQ", "NE", "LT", "GT", "LE", "GE"):
            return f"({a} {BINOP[k]} {b})"
        if k in ("AND", "AMP", "OR", "XOR"):
            return f"({a} {BINOP[k]} {b})"
        if typ == "REAL":
            a, b = self.as_type(a, at, "REAL"), self.as_type(b, bt, "REAL")
            if k == "SLASH":
                return f"_fdiv({a}, {b})"
            if k == "POW":
                return f"_pow({a}, {b})"
            return f"_f32({a} {BINOP[k]} {b})"
        wrap = WRAP.get(str(typ))
        if wrap is None:
            self.fail(op, f"{op} on {T.type_name(typ)}: not supported by the interpreter")  # type: ignore[attr-defined]
        if k in ("SLASH", "DIV"):
            return f"{wrap}(_idiv({a}, {b}))"
        if k == "MOD":
            return f"_imod({a}, {b})"
        return f"{wrap}({a} {BINOP[k]} {b})"

    # ------------------------------------------------------------------ calls
    def call(self, node: Tree) -> tuple[str, object]:
        target, *args = node.children
        head = target.children[0]
        name = str(head).upper().strip('"')
        typ = self.typed(node).type
        named = {str(a.children[0]).upper(): a.children[1] for a in args if a.data == "named_arg"}
        positional = [a.children[0] for a in args if a.data == "pos_arg"]
        if name in T.SFCS or name == "SFC64":
            return "_cpu.tick", typ
        if name in self.chk.blocks:  # type: ignore[attr-defined]
            self.fail(head, f"call of {name}: the interpreter calls FBs only as FBn.DBm(...) statements")  # type: ignore[attr-defined]
        arg = positional[0] if positional else named.get("IN")
        if name in CONVERT:
            code, _ = self.expr(arg)
            return CONVERT[name].format(code), typ
        if name == "ABS":
            code, t = self.expr(arg)
            return (f"abs({code})" if t == "REAL" else f"{WRAP[str(t)]}(abs({code}))"), typ
        if name == "ROUND":
            return f"_real_to_dint({self.expr(arg)[0]})", typ
        if name == "TRUNC":
            return f"_trunc({self.expr(arg)[0]})", typ
        if name in T.MATH_REAL:
            code, t = self.expr(arg)
            return f"_real_{name}({self.as_type(code, t, 'REAL')})", typ
        if name in T.SHIFTS:
            code, t = self.expr(named["IN"])
            n, _ = self.expr(named["N"])
            return f"_{name.lower()}({code}, {n}, {WIDTH[str(t)]})", typ
        if name == "SEL":
            g, _ = self.expr(named["G"])
            (a, at), (b, bt) = self.expr(named["IN0"]), self.expr(named["IN1"])
            return f"({self.as_type(b, bt, typ)} if {g} else {self.as_type(a, at, typ)})", typ
        if name in ("LIMIT", "MIN", "MAX"):
            keys = ["MN", "IN", "MX"] if name == "LIMIT" else sorted(named, key=lambda s: int(s[2:]))
            parts = []
            for key in keys:
                code, t = self.expr(named[key])
                parts.append(self.as_type(code, t, typ))
            fn = {"LIMIT": "_limit", "MIN": "min", "MAX": "max"}[name]
            return f"{fn}({', '.join(parts)})", typ
        self.fail(head, f"{name}: a function the interpreter does not know")  # type: ignore[attr-defined]
        raise AssertionError

    # ------------------------------------------------------------------ reads
    def read(self, p) -> str:
        from rig.plc.scl.compile import FMT

        if p.kind == "local":
            return p.ref
        if p.kind == "bit":
            return f"({p.ref}[{p.off}] & {1 << p.bit} != 0)"
        if p.kind == "dbit":
            return f"_rbit({p.ref}, {p.off})"
        if p.type in ("BYTE", "CHAR"):
            return f"{p.ref}[{p.off}]"
        fmt = FMT.get(str(p.type))
        if fmt is None:
            self.fail(Token("X", "", line=0), f"{p.what}: {T.type_name(p.type)} is no value the interpreter reads")  # type: ignore[attr-defined]
        return f"_u{fmt}({p.ref}, {p.off})[0]"


__all__ = ["ExprCompiler", "_line"]
