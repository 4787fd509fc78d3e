"""Restricted parser for the scalar sensing expressions of C^e and D^e in (19b).

A spec entry such as ``"0.5*(1 - beta*u[1])"`` becomes a CasADi expression of
``x``, ``u``, ``xe`` and the named parameters. Python's ``ast`` only tokenises
the text; every node is checked against a whitelist and translated by hand, so
nothing in a spec file is ever executed.
"""

from __future__ import annotations

import ast
import operator

import casadi as ca

from pacgen.errors import SpecError

FUNCTIONS = {
    "sqrt": (1, ca.sqrt),
    "exp": (1, ca.exp),
    "log": (1, ca.log),
    "abs": (1, ca.fabs),
    "sin": (1, ca.sin),
    "cos": (1, ca.cos),
    "tanh": (1, ca.tanh),
    "fmin": (2, ca.fmin),
    "fmax": (2, ca.fmax),
}
_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: lambda a, b: a**b,
}
VECTORS = ("x", "u", "xe")


def parse(text: str, field: str, symbols: dict, parameters: dict):
    """Translate ``text`` into a CasADi expression.

    ``symbols`` maps ``x``/``u``/``xe`` to CasADi column vectors, ``parameters``
    maps constant names to floats. Errors name ``field`` and the reason.
    """
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise SpecError(field, f"cannot parse expression {text!r}: {exc.msg}") from None
    return _Translator(field, text, symbols, parameters).visit(tree.body)


def names_used(text: str) -> set[str]:
    """Vector names (x, u, xe) an expression refers to; used to decide what Sigma^r depends on."""
    tree = ast.parse(text, mode="eval")
    return {n.value.id for n in ast.walk(tree) if isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name)}


class _Translator:
    def __init__(self, field, text, symbols, parameters):
        self.field, self.text = field, text
        self.symbols, self.parameters = symbols, parameters

    def fail(self, reason):
        raise SpecError(self.field, f"{reason} in expression {self.text!r}")

    def visit(self, node):
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                self.fail(f"constant {node.value!r} is not a number")
            return float(node.value)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](self.visit(node.left), self.visit(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            value = self.visit(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.Subscript):
            return self.subscript(node)
        if isinstance(node, ast.Call):
            return self.call(node)
        self.fail(f"'{ast.unparse(node)}' is not allowed (use numbers, names, x[i], u[i], xe[i], "
                  "+ - * / **, parentheses and the functions " + ", ".join(FUNCTIONS) + ")")

    def name(self, name):
        if name in self.parameters:
            return float(self.parameters[name])
        if name in VECTORS:
            self.fail(f"'{name}' must be indexed, e.g. {name}[0]")
        self.fail(f"unknown name '{name}' (known parameters: {', '.join(sorted(self.parameters)) or 'none'})")

    def subscript(self, node):
        if not isinstance(node.value, ast.Name) or node.value.id not in VECTORS:
            self.fail(f"'{ast.unparse(node)}' indexes something other than x, u or xe")
        vector = self.symbols[node.value.id]
        index = node.slice
        if not (isinstance(index, ast.Constant) and type(index.value) is int):
            self.fail(f"index of '{ast.unparse(node)}' must be an integer literal")
        if not 0 <= index.value < vector.shape[0]:
            self.fail(f"index {index.value} of '{node.value.id}' is out of range 0..{vector.shape[0] - 1}")
        return vector[index.value]

    def call(self, node):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            self.fail(f"unknown function '{ast.unparse(node.func)}' (allowed: {', '.join(FUNCTIONS)})")
        arity, function = FUNCTIONS[node.func.id]
        if node.keywords or len(node.args) != arity:
            self.fail(f"function '{node.func.id}' takes {arity} positional argument(s)")
        return function(*(self.visit(a) for a in node.args))
