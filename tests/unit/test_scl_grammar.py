"""The S7-SCL grammar accepts the constructs of STEP 7 V5.x SCL a CPU 314 program uses (small
snippets, each also clean for the checker), groups operators with SCL's precedence, and names
what STEP 7 expects where a source is wrong."""

from __future__ import annotations

import pytest

from rig.plc.scl import SclSyntaxError, check_text, parse

SNIPPETS = r"""
{ SCL_CreateDebugInfo := 'y'; SCL_OverwriteBlocks := 'y' }
TYPE UDT1
  STRUCT
    a : INT;
    b : REAL;
  END_STRUCT
END_TYPE

DATA_BLOCK DB5
TITLE = 'Snippets'
VERSION : '1.0'
AUTHOR : Rig
  STRUCT
    w : WORD;
    flag : BOOL;
    vals : ARRAY[1..4] OF INT := 4(0);
    u : UDT1;
  END_STRUCT
BEGIN
  w := W#16#00FF;
END_DATA_BLOCK

FUNCTION FC1 : INT
{ S7_m_c := 'true' }
VAR_INPUT
  x {S7_m_c := 'true'} : INT;
END_VAR
VAR_TEMP
  k, acc : INT;
  r : REAL;
  d : DINT;
  t : TIME;
  b : BYTE;
  dw : DWORD;
END_VAR
CONST
  LIMIT_HI := 100;
END_CONST
BEGIN
  (* a block comment
     over two lines *)
  acc := 0;   // a line comment
  FOR k := 1 TO 4 BY 1 DO
    acc := acc + DB5.vals[k];
    IF acc > LIMIT_HI THEN EXIT; END_IF;
  END_FOR;
  WHILE acc > 10 DO acc := acc DIV 2; END_WHILE;
  REPEAT acc := acc - 1; UNTIL acc <= 0 END_REPEAT;
  CASE x OF
    0: acc := 1;
    1, 2: acc := 2;
    3..5: acc := 3;
  ELSE
    acc := -1;
  END_CASE;
  r := 1.0E-3 * INT_TO_REAL(x) + 2.5 ** 2;
  d := ROUND(r) + TRUNC(r) + L#100000 + 16#FF + x MOD 3;
  acc := DINT_TO_INT(LIMIT(MN := L#-5, IN := d, MX := L#5));
  acc := MAX(IN1 := acc, IN2 := ABS(x));
  acc := MIN(IN1 := acc, IN2 := 3);
  acc := REAL_TO_INT(r);
  t := T#500MS;
  b := PIB0 AND B#16#0F;
  dw := DW#16#FFFF_0000 XOR SHL(IN := WORD_TO_DWORD(DB5.w), N := 4);
  DB5.flag := I0.2 & NOT Q4.1 OR M10.0 XOR (DB5.DBX2.0 = TRUE);
  PQB4 := b;
  PQW256 := INT_TO_WORD(acc);
  MW10 := DB5.DBW0;
  DB5.u.a := WORD_TO_INT(PIW260);
  IF x = 0 THEN RETURN; ELSIF x < 0 THEN acc := 0; ELSE acc := 1; END_IF;
  FC1 := acc;
END_FUNCTION

FUNCTION_BLOCK FB1
VAR_INPUT
  go : BOOL;
END_VAR
VAR_OUTPUT
  count : DINT;
END_VAR
VAR
  tick : TIME;
END_VAR
BEGIN
  tick := TIME_TCK();
  IF go THEN count := count + 1; END_IF;
END_FUNCTION_BLOCK

DATA_BLOCK DB6 FB1
BEGIN
END_DATA_BLOCK

ORGANIZATION_BLOCK OB1
TITLE = 'main'
VAR_TEMP
  info : ARRAY[0..19] OF BYTE;
  y : INT;
END_VAR
BEGIN
  y := FC1(x := 3);
  y := FC1(4);
  FB1.DB6(go := TRUE);
  y := DINT_TO_INT(DB6.count);
END_ORGANIZATION_BLOCK
"""


def test_the_snippets_parse_and_check_clean():
    parse(SNIPPETS)
    assert check_text(SNIPPETS) == []


def test_keywords_are_case_insensitive():
    assert check_text(SNIPPETS.replace("END_IF", "end_if").replace("BEGIN", "Begin")) == []


def _expr(text: str):
    prog = f"FUNCTION FC9 : VOID\nVAR_TEMP a, b, c, d : BOOL; i : INT; END_VAR\nBEGIN\n  {text};\nEND_FUNCTION\n"
    assign = parse(prog).children[0].children[-1].children[0].children[0]
    return assign.children[1]


def _shape(node):
    if node.data == "binop":
        return (_shape(node.children[0]), str(node.children[1]).upper(), _shape(node.children[2]))
    if node.data == "unop":
        return (str(node.children[0]).upper(), _shape(node.children[1]))
    return str(node.children[0])  # a literal's or a name's token


@pytest.mark.parametrize("text,shape", [
    ("a := b OR c AND d", ("b", "OR", ("c", "AND", "d"))),
    ("a := b XOR c OR d", (("b", "XOR", "c"), "OR", "d")),
    ("a := i = 1 AND i <> 2", (("i", "=", "1"), "AND", ("i", "<>", "2"))),
    ("a := i < 1 = b", (("i", "<", "1"), "=", "b")),
    ("a := NOT b AND c", (("NOT", "b"), "AND", "c")),
    ("i := 1 + 2 * 3", ("1", "+", ("2", "*", "3"))),
    ("i := 2 - 3 - 4", (("2", "-", "3"), "-", "4")),
    ("i := -i * 2", (("-", "i"), "*", "2")),
    ("i := 7 MOD 3 DIV 2", (("7", "MOD", "3"), "DIV", "2")),
])
def test_operators_group_with_scl_precedence(text, shape):
    assert _shape(_expr(text)) == shape


PROG = "FUNCTION FC9 : VOID\nVAR_TEMP i : INT; END_VAR\nBEGIN\n{body}\nEND_FUNCTION\n"


@pytest.mark.parametrize("body,line,words", [
    ("  CASE i OF\n    1: i := 2;\n", 7, "END_CASE here: the CASE of line 4"),
    ("  FOR i := 1 TO 3 DO\n    i := i;\n", 7, "END_FOR here: the FOR of line 4"),
    ("  REPEAT\n    i := i;\n", 7, "UNTIL ... END_REPEAT here: the REPEAT of line 4"),
    ("  i := 1\n  i := 2;\n", 4, "expects ';' at the end of line 4"),
    ("  i := (1 + 2;\n", 4, "')'"),
    ("  i := 1; { not a comment }\n", 4, "{ } attribute list"),
    ("  i := 1 ? 2;\n", 4, "no S7-SCL token"),
])
def test_a_syntax_error_says_where_and_what_step7_expects(body, line, words):
    with pytest.raises(SclSyntaxError) as err:
        parse(PROG.format(body=body), "x.scl")
    assert err.value.line == line and err.value.file == "x.scl"
    assert words in err.value.message, err.value.message
    assert str(err.value).startswith(f"x.scl:{line}:{err.value.column}: ")


def test_the_checker_knows_a_case_label_twice_and_exit_outside_a_loop():
    body = "  CASE i OF\n    1: i := 2;\n    0..1: i := 3;\n  END_CASE;\n  EXIT;\n"
    problems = check_text(PROG.format(body=body))
    assert [p.line for p in problems] == [6, 8]
    assert "appears twice" in problems[0].message and "EXIT outside a loop" in problems[1].message
