"""Python source for expressions whose constants are known when a model is built.

A vehicle's inertia, damping and restoring constants do not change during a run, and many of
them are structural zeros (a body symmetric about two planes has 10 non-zero entries of 36 in
``M``). The plant's right-hand side is therefore written once as a template here and compiled
for each vehicle with its constants as literals, leaving out every product by an exact zero, as a
Modelica tool folds parameters before it simulates (issue 12).

Leaving out ``0.0 * x`` from a sum does not change a finite result: ``s + 0.0 * x`` equals ``s``
in IEEE arithmetic for finite ``x`` (at most the sign of a zero result differs). So the compiled
function gives the values of the same expression with every term kept, bit for bit;
``fold=False`` keeps every term, which the tests use to show it.
"""

from __future__ import annotations

import itertools
import linecache

_serial = itertools.count(1)


def product(coefficient: float, factor: str, fold: bool = True) -> str | None:
    """``"c * factor"`` with ``c`` as an exact literal, or ``None`` if ``c`` is 0 and ``fold``.

    ``factor`` is pasted as written: ``product(-2.0, "cth * sphi")`` is ``(-2.0 * cth) * sphi``
    in Python's left-to-right order, the order of the expression it replaces.
    """
    if fold and coefficient == 0.0:
        return None
    return f"{float(coefficient)!r} * {factor}"


def total(terms) -> str:
    """The terms (strings; ``None`` for a dropped one) summed left to right, ``"0.0"`` if none is left."""
    kept = [t for t in terms if t is not None]
    return " + ".join(kept) if kept else "0.0"


def linear_combination(coefficients, names, fold: bool = True) -> str:
    """``c1 * n1 + c2 * n2 + ...`` in this order, products by a zero ``c`` left out when ``fold``."""
    return total(product(c, n, fold) for c, n in zip(coefficients, names))


def compile_function(name: str, arguments: str, body: list[str], namespace: dict):
    """The function ``def name(arguments): body`` compiled in ``namespace``.

    The source is registered with :mod:`linecache` under a file name of its own, so that a
    traceback through it shows the generated lines, and kept as ``function.source``.
    """
    source = "\n".join([f"def {name}({arguments}):", *("    " + line for line in body)]) + "\n"
    filename = f"<auh_formation.codegen {name} #{next(_serial)}>"
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    scope = dict(namespace)
    exec(compile(source, filename, "exec"), scope)  # noqa: S102 - our own template, literals only
    function = scope[name]
    function.source = source
    return function


def matrix_vector(A, fold: bool = True):
    """``f(x) -> A x`` for a constant ``(n, n)`` matrix ``A``, compiled (a tuple of floats).

    Each row is summed left to right, like a row-by-row product; numpy's ``A @ x`` may sum in
    another order, so the two agree to rounding, not bit for bit.
    """
    rows = [[float(a) for a in row] for row in A]
    names = [f"x{k}" for k in range(len(rows))]
    body = [f"{', '.join(names)}, = x",
            "return (" + " ".join(f"{linear_combination(row, names, fold)}," for row in rows) + ")"]
    return compile_function("matrix_vector", "x", body, {})
