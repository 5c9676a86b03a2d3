"""Arithmetic expressions of a problem file, read by a whitelisted AST reader (nothing is evaluated).

``parse_expression("2*sin(theta) + 8*torque", ["theta", "omega", "torque"])`` parses the text with
``ast.parse(mode="eval")`` and accepts only these nodes:

- numbers (int or float literals), the constants ``pi`` and ``e``, and the given variable names;
- the binary operators ``+ - * / **`` and unary ``-`` / ``+``;
- calls of the functions in :data:`FUNCTIONS` by name, with positional arguments only.

Anything else (attributes, subscripts, comparisons, lambdas, keywords, strings, unknown names or
functions) is refused with an :class:`ExpressionError` that names it and its column. The text is never
passed to ``eval`` or ``compile``, and never to sympy's ``parse_expr`` (which evaluates its input): the
tree is walked by :meth:`Expression.numpy` and :meth:`Expression.torch`, which build a numpy function
and a torch function of the same tree (the torch one for gradients).
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Expression", "ExpressionError", "FUNCTIONS", "parse_expression"]

MAX_LENGTH = 10_000  # characters of one expression
MAX_NODES = 2_000  # AST nodes of one expression (and the nesting depth is bounded by Python's parser)
CONSTANTS = {"pi": math.pi, "e": math.e}

# name -> (number of arguments, numpy function, the torch function's name in ``torch``)
FUNCTIONS: dict[str, tuple[int, Callable[..., Any], str]] = {
    "sin": (1, np.sin, "sin"), "cos": (1, np.cos, "cos"), "tan": (1, np.tan, "tan"),
    "exp": (1, np.exp, "exp"), "log": (1, np.log, "log"), "sqrt": (1, np.sqrt, "sqrt"),
    "tanh": (1, np.tanh, "tanh"), "abs": (1, np.abs, "abs"), "asin": (1, np.arcsin, "asin"),
    "acos": (1, np.arccos, "acos"), "atan": (1, np.arctan, "atan"), "sinh": (1, np.sinh, "sinh"),
    "cosh": (1, np.cosh, "cosh"), "sign": (1, np.sign, "sign"),
    "sigmoid": (1, lambda x: 0.5 * (1.0 + np.tanh(0.5 * x)), "sigmoid"),
    "atan2": (2, np.arctan2, "atan2"), "min": (2, np.minimum, "minimum"), "max": (2, np.maximum, "maximum"),
}


class ExpressionError(ValueError):
    """An expression outside the allowed grammar (the message names the offending part)."""


_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_UNARY = {ast.USub: "-", ast.UAdd: "+"}


@dataclass(frozen=True)
class Expression:
    """A parsed expression: its text, the variables it may use, and its checked tree."""

    text: str
    variables: tuple[str, ...]
    tree: ast.expr

    @property
    def used(self) -> set[str]:
        """The variable names that occur in it."""
        return {n.id for n in ast.walk(self.tree) if isinstance(n, ast.Name) and n.id in self.variables}

    def numpy(self) -> Callable[[np.ndarray], np.ndarray]:
        """f(X) for X of shape (M, len(variables)), float64 -> (M,)."""
        index = {name: k for k, name in enumerate(self.variables)}

        def f(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=np.float64)
            with np.errstate(all="ignore"):
                out = _walk(self.tree, lambda name: x[:, index[name]], _NUMPY_OPS)
            return np.broadcast_to(np.asarray(out, dtype=np.float64), (x.shape[0],)).copy()

        return f

    def torch(self) -> Callable[[Any], Any]:
        """The same function on a torch tensor (M, len(variables)) -> (M,), differentiable."""
        import torch

        index = {name: k for k, name in enumerate(self.variables)}

        def f(x: torch.Tensor) -> torch.Tensor:
            out = _walk(self.tree, lambda name: x[:, index[name]], _TORCH_OPS)
            if not isinstance(out, torch.Tensor):
                out = torch.as_tensor(out, dtype=x.dtype)
            return out.expand(x.shape[0]) if out.ndim == 0 else out

        return f


def _walk(node: ast.expr, var: Callable[[str], Any], ops: dict[str, Any]) -> Any:
    """Evaluate the checked tree bottom-up with the operations ``ops`` (numpy or torch)."""
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return CONSTANTS[node.id] if node.id in CONSTANTS else var(node.id)
    if isinstance(node, ast.UnaryOp):
        v = _walk(node.operand, var, ops)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp):
        a, b = _walk(node.left, var, ops), _walk(node.right, var, ops)
        op = _BINARY[type(node.op)]
        return a + b if op == "+" else a - b if op == "-" else a * b if op == "*" else a / b if op == "/" \
            else ops["pow"](a, b)
    assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    args = [_walk(a, var, ops) for a in node.args]
    return ops["call"](node.func.id, args)


def _np_call(name: str, args: list[Any]) -> Any:
    return FUNCTIONS[name][1](*args)


def _torch_call(name: str, args: list[Any]) -> Any:
    import torch

    fn = getattr(torch, FUNCTIONS[name][2])
    tensors = [a for a in args if isinstance(a, torch.Tensor)]
    like = tensors[0] if tensors else None
    args = [a if isinstance(a, torch.Tensor) else torch.as_tensor(a, dtype=torch.float64 if like is None
                                                                   else like.dtype) for a in args]
    return fn(*args)


def _torch_pow(a: Any, b: Any) -> Any:
    import torch

    if not isinstance(a, torch.Tensor) and not isinstance(b, torch.Tensor):
        return float(a) ** float(b)
    return torch.pow(a, b)


_NUMPY_OPS = {"pow": np.power, "call": _np_call}
_TORCH_OPS = {"pow": _torch_pow, "call": _torch_call}


def _check(node: ast.AST, variables: set[str], text: str) -> None:
    where = f" at column {getattr(node, 'col_offset', 0) + 1} of {text!r}"
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise ExpressionError(f"only numbers are allowed as constants, got {node.value!r}{where}")
        if not math.isfinite(float(node.value)):
            raise ExpressionError(f"the number {node.value!r} is not finite{where}")
    elif isinstance(node, ast.Name):
        if node.id not in variables and node.id not in CONSTANTS:
            hint = f"; {node.id}() is a function" if node.id in FUNCTIONS else ""
            raise ExpressionError(
                f"unknown name {node.id!r}{where}; allowed: {', '.join(sorted(variables))}, pi, e{hint}")
    elif isinstance(node, ast.UnaryOp):
        if type(node.op) not in _UNARY:
            raise ExpressionError(f"the operator {type(node.op).__name__} is not allowed{where}")
        _check(node.operand, variables, text)
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINARY:
            raise ExpressionError(
                f"the operator {type(node.op).__name__} is not allowed{where}; allowed: + - * / **")
        _check(node.left, variables, text)
        _check(node.right, variables, text)
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else ast.dump(node.func)[:40]
            raise ExpressionError(
                f"the function {name!r} is not allowed{where}; allowed: {', '.join(sorted(FUNCTIONS))}")
        if node.keywords:
            raise ExpressionError(f"keyword arguments are not allowed{where}")
        nargs = FUNCTIONS[node.func.id][0]
        if len(node.args) != nargs:
            raise ExpressionError(f"{node.func.id}() takes {nargs} argument(s), got {len(node.args)}{where}")
        for a in node.args:
            if isinstance(a, ast.Starred):
                raise ExpressionError(f"starred arguments are not allowed{where}")
            _check(a, variables, text)
    else:
        raise ExpressionError(f"{type(node).__name__} is not allowed in an expression{where}")


def parse_expression(text: Any, variables: Sequence[str]) -> Expression:
    """Parse ``text`` (a str or a number) into an :class:`Expression` over ``variables``; refuses
    everything outside the grammar of the module docstring."""
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ExpressionError(f"an expression must be a string or a number, got {type(text).__name__}")
    text = str(text)
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression of {len(text)} characters is longer than {MAX_LENGTH}")
    if "__" in text:
        raise ExpressionError(f"double underscores are not allowed in an expression: {text!r}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(f"cannot parse the expression {text!r}: {getattr(err, 'msg', err)}") from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise ExpressionError(f"the expression {text[:60]!r}... has more than {MAX_NODES} parts")
    variables = tuple(str(v) for v in variables)
    _check(tree.body, set(variables), text)
    return Expression(text=text, variables=variables, tree=tree.body)
