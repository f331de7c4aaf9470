"""The Lark grammar of reward expressions (LALR(1), so parsing never recurses).

Precedence, lowest first: ``or``; ``and``; ``not``; comparisons (non-chaining);
``+ -``; ``* /``; unary ``- +``; ``**`` (right-associative, binds tighter than a
unary minus on its left: ``-x**2 == -(x**2)``); postfix ``.x`` / ``[i]``; atoms.
"""

from __future__ import annotations

GRAMMAR = r"""
?start: expr

?expr: or_expr

?or_expr: and_expr
        | or_expr OR and_expr                -> binary

?and_expr: not_expr
         | and_expr AND not_expr             -> binary

?not_expr: comparison
         | NOT not_expr                      -> unary

?comparison: sum
           | sum COMP_OP sum                 -> binary

?sum: product
    | sum ADD_OP product                     -> binary

?product: factor
        | product MUL_OP factor              -> binary

?factor: power
       | ADD_OP factor                       -> unary

?power: postfix
      | postfix POW factor                   -> binary

?postfix: atom
        | postfix "." NAME                   -> component
        | postfix LSQB expr RSQB             -> index

?atom: NUMBER                                -> number
     | TRUE                                  -> true
     | FALSE                                 -> false
     | NAME                                  -> name
     | PREV "." NAME                         -> prev_name
     | NAME "(" [args] RPAR                  -> call
     | LSQB args RSQB                        -> vector
     | "(" expr ")"

args: expr ("," expr)*

OR: "or"
AND: "and"
NOT: "not"
TRUE: "true"
FALSE: "false"
PREV: "prev"
COMP_OP: "<=" | ">=" | "==" | "!=" | "<" | ">"
ADD_OP: "+" | "-"
MUL_OP: "*" | "/"
POW: "**"
LSQB: "["
RSQB: "]"
RPAR: ")"
NAME: /[A-Za-z_][A-Za-z0-9_]*/
NUMBER: /([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?/

%ignore /[ \t\r\n]+/
"""

#: How terminals are named in syntax error messages.
TERMINAL_NAMES: dict[str, str] = {
    "OR": "'or'",
    "AND": "'and'",
    "NOT": "'not'",
    "TRUE": "'true'",
    "FALSE": "'false'",
    "PREV": "'prev'",
    "COMP_OP": "a comparison",
    "ADD_OP": "'+' or '-'",
    "MUL_OP": "'*' or '/'",
    "POW": "'**'",
    "LSQB": "'['",
    "RSQB": "']'",
    "LPAR": "'('",
    "RPAR": "')'",
    "COMMA": "','",
    "DOT": "'.'",
    "NAME": "a name",
    "NUMBER": "a number",
    "$END": "the end of the expression",
}
