"""Python source for expressions whose constants are known when a model is built.

A vehicle's inertia, damping and restoring constants do not change during a run, and many of
them are structural zeros (a body symmetric about two planes has 10 non-zero entries of 36 in
``M``). The plant's right-hand side is therefore written once as a template and compiled for
each vehicle with its constants as literals, leaving out every product by an exact zero, as a
Modelica tool folds parameters before it simulates (issue 12, docs/deviations.md D56).

Leaving out ``0.0 * x`` from a sum does not change a finite result: ``s + 0.0 * x`` equals ``s``
in IEEE arithmetic for finite ``x``; at most the sign of a zero result differs. ``fold=False``
keeps every term, which the tests use to show it.

Compiled functions are cached by their source (:func:`compile_function`) and looked up by a
short key of the constants they are built from (:data:`kernels`, :func:`key_of`), so a model
keeps only data, which its FMU state can copy and serialise, and building the same vehicle
again compiles nothing. The caches are bounded.
"""

from __future__ import annotations

import hashlib
import linecache
import math
import re

#: entries kept in each cache; the oldest goes first (a campaign worker builds many models)
CACHE_SIZE = 256


def literal(value: float) -> str:
    """``value`` as a Python literal that reads back to the same float; it must be finite."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"the constant {value!r} is not finite: a compiled expression needs finite constants")
    return repr(value)


def product(coefficient: float, factor: str, fold: bool = True) -> str | None:
    """``"c * factor"`` with ``c`` as an exact literal, or ``None`` if ``c`` is 0 and ``fold``.

    ``factor`` is pasted as written: ``product(-2.0, "cth * sphi")`` is ``(-2.0 * cth) * sphi``
    in Python's left-to-right order, the order of the expression it replaces.
    """
    if fold and coefficient == 0.0:
        return None
    return f"{literal(coefficient)} * {factor}"


def total(terms) -> str:
    """The terms (strings; ``None`` for a dropped one) summed left to right, ``"0.0"`` if none is left."""
    kept = [t for t in terms if t is not None]
    return " + ".join(kept) if kept else "0.0"


def linear_combination(coefficients, names, fold: bool = True) -> str:
    """``c1 * n1 + c2 * n2 + ...`` in this order, products by a zero ``c`` left out when ``fold``."""
    return total(product(c, n, fold) for c, n in zip(coefficients, names))


def digest(*values) -> str:
    """A short key of the ``repr`` of ``values`` (floats print exactly), for :data:`kernels`."""
    return hashlib.blake2b(repr(values).encode(), digest_size=12).hexdigest()


def _remembered(memo: dict, spec: tuple, tag, make):
    """``make()`` for ``(spec, tag)``, remembered for this very ``spec`` object (bounded).

    The memo holds the tuple, so its ``id`` cannot be reused while the entry lives; a spec that
    an FMU state restore replaced is another object and gets its own entry.
    """
    entry = memo.get(id(spec))
    if entry is None or entry[0] is not spec or entry[1] is not tag:
        if len(memo) >= CACHE_SIZE:
            memo.pop(next(iter(memo)))
        entry = memo[id(spec)] = (spec, tag, make())
    return entry[2]


_keys: dict[int, tuple] = {}
_built: dict[int, tuple] = {}


def key_of(spec: tuple) -> str:
    """:func:`digest` of ``spec``, computed once per tuple object.

    A model keeps the constants its kernels are built from as one tuple (``spec``) and asks for
    its key every step, so a key can never disagree with the constants the kernel is built from.
    """
    return _remembered(_keys, spec, None, lambda: digest(spec))


def compiled_for(spec: tuple, build):
    """``build(spec)`` (compiled functions), shared by every spec with the same :func:`key_of` and
    remembered for this very object, so a model that asks every step pays one dictionary lookup."""
    return _remembered(_built, spec, build, lambda: kernels.get((build.__qualname__, key_of(spec)), lambda: build(spec)))


class BoundedCache:
    """A mapping that keeps the last :data:`CACHE_SIZE` entries, with ``get(key, build)``."""

    def __init__(self, on_evict=None):
        self._entries: dict = {}
        self._on_evict = on_evict

    def get(self, key, build):
        """The entry of ``key``, made by ``build()`` the first time."""
        entry = self._entries.get(key)
        if entry is None:
            entry = self._entries[key] = build()
            if len(self._entries) > CACHE_SIZE:
                old_key = next(iter(self._entries))
                old = self._entries.pop(old_key)
                if self._on_evict is not None:
                    self._on_evict(old_key, old)
        return entry

    def __len__(self) -> int:
        return len(self._entries)


def _forget_source(source: str, function) -> None:
    linecache.cache.pop(function.__code__.co_filename, None)


_by_source = BoundedCache(on_evict=_forget_source)

#: compiled functions by a key of their maker's choice (e.g. the vehicle's digest and ``k_u``)
kernels = BoundedCache()


def compile_function(name: str, arguments: str, body: list[str], namespace: dict):
    """The function ``def name(arguments): body``, compiled in ``namespace`` (cached by source).

    ``namespace`` must hold only library functions (``cos``, ``check_pitch``): every constant
    belongs in the source, which is the cache's key. The source is registered with
    :mod:`linecache` under a file name of its own, so that a traceback through it shows the
    generated lines, and kept as ``function.source``.
    """
    source = "\n".join([f"def {name}({arguments}):", *("    " + line for line in body)]) + "\n"

    def build():
        filename = f"<auh_formation.codegen {name} {digest(source)}>"
        linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
        scope = dict(namespace)
        exec(compile(source, filename, "exec"), scope)  # noqa: S102 - our own template, literals only
        function = scope[name]
        function.source = source
        return function

    return _by_source.get(source, build)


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


_NAME = re.compile(r"(?<![\w.])[A-Za-z_]\w*")


def render(expression: str, names: dict) -> str:
    """``expression`` with each name in ``names`` replaced by its value (a string, or a float
    written as an exact literal, negative ones in parentheses so that ``-x`` and ``x**3`` keep
    their meaning). Names not in ``names`` (functions such as ``abs``) stay.

    ``render("x2_hat + L1 * (y - x1_hat)", {"x2_hat": "x2[0]", "L1": 15.0, ...})`` is
    ``"x2[0] + 15.0 * (y[0] - x1[0])"``: one equation, written once, compiled per DOF.
    """
    def value(match):
        name = match.group()
        if name not in names:
            return name
        v = names[name]
        if isinstance(v, str):
            return v
        text = literal(v)
        return f"({text})" if text.startswith("-") else text

    return _NAME.sub(value, expression)


def expression_function(name: str, arguments: str, expressions, doc: str, namespace=None):
    """``def name(arguments): return expressions``, compiled: the equations in ``expressions``
    (strings over the ``arguments``) evaluated as written, on floats or numpy arrays alike (one
    expression gives its value, several a tuple)."""
    function = compile_function(name, arguments, [f"return {', '.join(expressions)}"], namespace or {})
    function.__doc__ = doc
    return function


def assignments(steps, names: dict, suffix) -> list[str]:
    """Lines ``name{suffix} = expression`` for the ``(name, expression)`` pairs of ``steps`` in
    order, each :func:`render`-ed with ``names`` and the names set before it (as ``name{suffix}``)."""
    names, lines = dict(names), []
    for name, expression in steps:
        lines.append(f"{name}{suffix} = {render(expression, names)}")
        names[name] = f"{name}{suffix}"
    return lines


def returned(columns, n: int, brackets: str = "[]") -> str:
    """``return [a0, .., a{n-1}], [b0, ..], ..`` for the column names ``columns`` (``brackets``
    ``"()"`` gives tuples)."""
    opening, closing = brackets
    return "return " + ", ".join(opening + "".join(f"{c}{j}, " for j in range(n)) + closing for c in columns)
