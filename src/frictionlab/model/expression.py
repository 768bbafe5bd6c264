"""The bounded evaluator behind ``[reference] kind = "expression"``: a user's formula of t.

Whatever a user types is capped before it is evaluated, so no input can hang or exhaust the
process: the source length (Python's own parser recurses: ~3,000 nested unary minuses raise
RecursionError inside ``ast.parse``, ~20,000 MemoryError), the number of nodes and the nesting
depth of the syntax tree, and every constant exponent. Numbers are floats, never Python's exact
integers (for which ``9**9**9`` would run for hours), and every arithmetic failure of a
constant part (division by zero, overflow, a complex power, a non-finite value) is a
ConfigError naming the part that failed. Parts that depend on t stay CasADi expressions; their
values on a horizon are checked by ``reference.check_finite``.
"""

import ast
import math
import operator

import casadi as ca

from ..errors import ConfigError

#: Longest expression [characters]: a reference is a line, not a program.
MAX_CHARS = 1000
#: Most nodes of the syntax tree, and its deepest nesting (a left-nested sum of k terms is k deep).
MAX_NODES = 500
MAX_DEPTH = 100
#: Largest |b| of a constant exponent in a ** b (t**3 needs 3; 10**100000 is a typo).
MAX_EXPONENT = 100.0

#: name -> (CasADi function, number of arguments)
FUNCS = {
    "sin": (ca.sin, 1), "cos": (ca.cos, 1), "tan": (ca.tan, 1), "atan": (ca.atan, 1), "exp": (ca.exp, 1),
    "log": (ca.log, 1), "sqrt": (ca.sqrt, 1), "tanh": (ca.tanh, 1), "fabs": (ca.fabs, 1), "abs": (ca.fabs, 1),
    "fmin": (ca.fmin, 2), "fmax": (ca.fmax, 2),
}
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.Pow: operator.pow}
_ALLOWED_NODES = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Call, ast.Name, ast.Load, ast.Constant,
                  *_BINOPS, ast.USub, ast.UAdd)


def quote(text: str) -> str:
    """``text`` for an error message: its repr, cut to 60 characters when it is long."""
    return repr(text) if len(text) <= 80 else f"{text[:60]!r}... ({len(text):,} characters)"


def _fail(text: str, why: str) -> ConfigError:
    return ConfigError(f"reference.expression = {quote(text)}: {why}")


def parse(text) -> ast.Expression:
    """The checked syntax tree of ``text``; ConfigError naming the offending part otherwise."""
    if not isinstance(text, str):
        raise ConfigError(f"reference.expression = {text!r} is invalid: must be a string")
    if len(text) > MAX_CHARS:
        raise _fail(text, f"{len(text):,} characters long: the limit is {MAX_CHARS:,}")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ConfigError(f"reference.expression = {quote(text)} is not a valid expression: {exc.msg}") from None
    except (RecursionError, MemoryError):
        raise _fail(text, f"nested too deeply to parse (the limit is {MAX_DEPTH} levels)") from None
    nodes = list(ast.walk(tree))   # iterative, and at most a few thousand within MAX_CHARS
    if len(nodes) > MAX_NODES:
        raise _fail(text, f"{len(nodes)} syntax-tree nodes (numbers, names, operators, calls): more than {MAX_NODES} (the limit)")
    called = {id(n.func) for n in nodes if isinstance(n, ast.Call)}
    stack = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise _fail(text, f"nested more than {MAX_DEPTH} levels deep (the limit)")
        _check_node(text, node, called)
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return tree


def _check_node(text: str, node: ast.AST, called: set) -> None:
    if not isinstance(node, _ALLOWED_NODES):
        raise _fail(text, f"{type(node).__name__} is not allowed; use numbers, t, pi, + - * / ** and {sorted(FUNCS)}")
    if isinstance(node, ast.Name):
        if node.id not in {"t", "pi", *FUNCS}:
            raise _fail(text, f"unknown name {node.id!r}; allowed: t, pi, {', '.join(sorted(FUNCS))}")
        if node.id in FUNCS and id(node) not in called:
            raise _fail(text, f"{node.id!r} is a function: call it, e.g. {node.id}(t)")
    if isinstance(node, ast.Call):
        if not (isinstance(node.func, ast.Name) and node.func.id in FUNCS):
            raise _fail(text, f"only calls to {sorted(FUNCS)} are allowed")
        arity = FUNCS[node.func.id][1]
        if node.keywords or len(node.args) != arity:
            raise _fail(text, f"{_part(text, node)!r}: {node.func.id} takes {arity} argument(s), no keywords")
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise _fail(text, f"constant {node.value!r} is not a number")
        try:
            ok = math.isfinite(float(node.value))
        except OverflowError:
            ok = False
        if not ok:
            raise _fail(text, f"the number {_part(text, node)[:40]!r} is too large for a float (about 1.8e308 at most)")


def _part(text: str, node: ast.AST) -> str:
    return ast.get_source_segment(text, node) or ast.unparse(node)


def evaluate(text: str, tree: ast.Expression, t):
    """The value of the checked ``tree`` at ``t`` (a CasADi expression or a number): floats where
    a part is constant, CasADi expressions where it depends on t."""

    def ev(node):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return t if node.id == "t" else math.pi
        if isinstance(node, ast.UnaryOp):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp):
            a, b = ev(node.left), ev(node.right)
            if isinstance(node.op, ast.Pow) and isinstance(b, float) and not abs(b) <= MAX_EXPONENT:
                raise _fail(text, f"{_part(text, node)!r}: the exponent {b:.6g} is outside "
                                  f"[-{MAX_EXPONENT:g}, {MAX_EXPONENT:g}] (the limit)")
            try:
                value = _BINOPS[type(node.op)](a, b)
            except ZeroDivisionError:
                raise _fail(text, f"{_part(text, node)!r} divides by zero") from None
            except OverflowError:
                raise _fail(text, f"{_part(text, node)!r} overflows (beyond about 1.8e308)") from None
        else:   # ast.Call, checked by parse
            fn = FUNCS[node.func.id][0]
            value = fn(*(ev(a) for a in node.args))
        if isinstance(value, complex) or (isinstance(value, float) and not math.isfinite(value)):
            raise _fail(text, f"{_part(text, node)!r} = {value} is not a finite real number")
        return value

    return ev(tree.body)
