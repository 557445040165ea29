"""The labeling sandbox's capability layer: what model-written code can *reach*, whatever it
spells (docs/untrusted-input.md and docs/labeling.md).

The static gate (:mod:`harness.larm.labeling`) refuses syntax; this module makes the checked
code harmless by construction:

- **No module is reachable.** A function's globals hold only :class:`Namespace` objects: frozen
  tables of allow-listed numeric functions and constants (``np.sum``, ``jnp.where``), never
  ``numpy`` or ``jax.numpy`` themselves, so an alias (``m = np``), a container (``(np,)[0]``)
  or ``getattr`` still reaches only the table.
- **Every attribute read goes through one guard.** :func:`guard_tree` rewrites each ``x.attr``
  (and the ``getattr``/``hasattr`` builtins) into a call of :meth:`Guard.getattr`, which
  answers only for listed attributes of listed types: array ``shape``/``sum``/..., the
  family's state views (their public data fields and a few read-only methods), plain
  containers' read methods. Never a dunder or private name, never ``tofile``/``dump``/
  ``ctypes``/``base``, never a module, frame, code object or function internals.

A refusal raises :class:`SandboxViolation`, which names the type and the attribute.
"""

from __future__ import annotations

import ast
import builtins
import functools
import importlib
import inspect
import sys
import types
from typing import Any, Iterable

import numpy as np

#: The name the rewritten code calls; a dunder, which the static gate refuses in model code,
#: so model code can neither read nor shadow it.
GUARD_NAME = "__larm_getattr__"

SAFE_BUILTINS = frozenset({
    "abs", "all", "any", "bool", "dict", "enumerate", "filter", "float", "frozenset", "getattr",
    "hasattr", "int", "isinstance", "len", "list", "map", "max", "min", "range", "reversed",
    "round", "set", "sorted", "str", "sum", "tuple", "zip", "next", "iter",
})

#: Functions and constants of ``numpy`` / ``jax.numpy`` a labeling function may use; ``linalg``
#: is a namespace of its own (``norm`` only).
NUMERIC_FUNCTIONS = frozenset({
    "abs", "absolute", "all", "allclose", "any", "arange", "argmax", "argmin", "array",
    "array_equal", "asarray", "bool_", "ceil", "clip", "concatenate", "cos", "count_nonzero",
    "cumsum", "diff", "dot", "equal", "exp", "float32", "float64", "floor", "full", "greater",
    "greater_equal", "hypot", "inf", "int8", "int16", "int32", "int64", "isclose", "isfinite",
    "isin", "isnan", "less", "less_equal", "logical_and", "logical_not", "logical_or",
    "logical_xor", "max", "maximum", "mean", "min", "minimum", "mod", "nan", "nonzero",
    "not_equal", "ones", "ones_like", "pi", "prod", "round", "shape", "sign", "sin", "size",
    "sqrt", "square", "stack", "sum", "take", "uint8", "where", "zeros", "zeros_like",
})
LINALG_FUNCTIONS = frozenset({"norm"})

#: Attributes never answered, on any type (file and memory access, interpreter internals).
NEVER = frozenset({
    "tofile", "dump", "dumps", "ctypes", "base", "data", "flags", "setflags", "fill", "itemset",
    "put", "resize", "byteswap", "partition", "view", "format", "format_map", "mro",
    "gi_frame", "gi_code", "gi_yieldfrom", "cr_frame", "cr_code", "ag_frame", "ag_code",
    "f_globals", "f_locals", "f_builtins", "f_back", "f_code", "tb_frame", "tb_next",
    "func_globals", "func_code", "system", "popen", "load", "save", "savez", "fromfile",
})

_ARRAY = frozenset({
    "shape", "dtype", "ndim", "size", "T", "sum", "any", "all", "max", "min", "mean", "std",
    "argmax", "argmin", "astype", "item", "tolist", "reshape", "flatten", "ravel", "copy",
    "nonzero", "clip", "round", "prod", "cumsum", "squeeze", "transpose", "real", "imag",
})
_READ_LIST = frozenset({"index", "count", "copy"})
# Container mutators are answered (a function builds its own lists); on data of its input
# the static gate refuses them by name and the probe's mutation check catches the rest.
_BUILTIN_TYPES: dict[type, frozenset[str]] = {
    str: frozenset({"lower", "upper", "startswith", "endswith", "strip", "lstrip", "rstrip",
                    "split", "rsplit", "replace", "join", "isdigit", "isalpha", "isalnum",
                    "count", "find", "index", "title", "capitalize", "casefold",
                    "splitlines"}),
    list: _READ_LIST | {"append", "extend", "insert", "pop", "remove", "clear", "sort",
                        "reverse"},
    tuple: frozenset({"index", "count"}),
    dict: frozenset({"get", "keys", "values", "items", "copy", "pop", "update",
                     "setdefault"}),
    set: frozenset({"union", "intersection", "difference", "symmetric_difference",
                    "issubset", "issuperset", "isdisjoint", "copy", "add", "discard",
                    "remove", "update"}),
    frozenset: frozenset({"union", "intersection", "difference", "symmetric_difference",
                          "issubset", "issuperset", "isdisjoint", "copy"}),
    bool: frozenset(), int: frozenset({"real", "imag", "bit_length"}),
    float: frozenset({"real", "imag", "is_integer"}),
    np.ndarray: _ARRAY, np.generic: _ARRAY,
    np.dtype: frozenset({"name", "kind", "itemsize"}),
    np.ufunc: frozenset({"reduce", "accumulate", "outer"}),
}
_DATA = (type(None), bool, int, float, complex, str, tuple, list, dict, set, frozenset,
         np.ndarray, np.generic)


class SandboxViolation(AttributeError):
    """Model-written code reached for something the sandbox does not give it. An
    AttributeError, so that ``hasattr`` says False and ``getattr``'s default is returned, as
    they would for an attribute that is not there: nothing is reached either way."""


class Namespace:
    """A frozen stand-in for a module: allow-listed members only, nothing else reachable.
    Its own attributes are private (``_members``), which the guard never answers."""

    __slots__ = ("_label", "_members")

    def __init__(self, label: str, members: dict[str, Any]):
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "_members", types.MappingProxyType(dict(members)))

    def __getattr__(self, name: str) -> Any:  # trusted code (and the guard) read members
        try:
            return self._members[name]
        except KeyError:
            raise AttributeError(f"{self._label} has no member {name!r}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise SandboxViolation(f"{self._label} is read-only")

    def __reduce__(self):
        raise TypeError(f"{self._label} cannot be pickled")

    def __repr__(self) -> str:
        return f"<sandbox namespace {self._label}>"


@functools.lru_cache(maxsize=None)
def numeric_namespace(label: str, module_name: str) -> Namespace:
    """``numpy`` or ``jax.numpy`` as a :class:`Namespace` of :data:`NUMERIC_FUNCTIONS`; built
    once per process (it is immutable, so every labeling module may share it)."""
    module = importlib.import_module(module_name)
    members = {n: getattr(module, n) for n in NUMERIC_FUNCTIONS if hasattr(module, n)}
    linalg = getattr(module, "linalg", None)
    if linalg is not None:
        members["linalg"] = Namespace(f"{label}.linalg", {
            n: getattr(linalg, n) for n in LINALG_FUNCTIONS if hasattr(linalg, n)})
    return Namespace(label, members)


def _resolve(spec: str) -> list[type]:
    """``"module:Class"`` -> [Class]; ``"module:*"`` -> every class defined in the module."""
    module_name, _, name = spec.partition(":")
    module = importlib.import_module(module_name)
    if name != "*":
        return [getattr(module, name)]
    return [c for c in vars(module).values()
            if inspect.isclass(c) and c.__module__ == module_name]


def _jax_types() -> dict[type, frozenset[str]]:
    """Array types of JAX (tracers are ``jax.Array`` by registration) and its ``.at[...]``
    helpers, once JAX is loaded (the guard never imports it)."""
    if "jax" not in sys.modules:
        return {}
    import jax
    from jax._src.core import Tracer  # what traced arrays are (jax.Array only by isinstance)
    # the types of x.at and x.at[i], named rather than made: making an array would start
    # JAX's backend (and its imports) in a process that only has JAX loaded
    from jax._src.numpy.array_methods import _IndexUpdateHelper, _IndexUpdateRef

    updates = frozenset({"set", "get", "add", "multiply", "min", "max"})
    return {jax.Array: _ARRAY | {"at"}, Tracer: _ARRAY | {"at"}, _IndexUpdateHelper: frozenset(),
            _IndexUpdateRef: updates}


class Guard:
    """The one attribute reader of model-written code. ``views`` are the family's state
    classes (``"module:Class"`` or ``"module:*"``) with the read-only methods they answer
    besides their public data fields: ``((spec, methods), ...)``."""

    def __init__(self, views: Iterable[tuple[str, Iterable[str]]] = ()):
        self._view_specs = tuple((s, frozenset(m)) for s, m in views)
        self._views: list[tuple[type, frozenset[str]]] | None = None
        self._jax: dict[type, frozenset[str]] = {}
        self._data: tuple[type, ...] = _DATA
        self._cache: dict[type, tuple[frozenset[str], bool] | None] = {}

    def _rule(self, cls: type) -> tuple[frozenset[str], bool] | None:
        """(answered attributes, whether public data fields count too) for ``cls``."""
        if cls in self._cache:
            return self._cache[cls]
        if self._views is None:
            self._views = [(c, m) for s, m in self._view_specs for c in _resolve(s)]
        if not self._jax:
            self._jax = _jax_types()
            # What a state view's field may hold: data, other views, JAX arrays (tracers too).
            self._data = _DATA + tuple(c for c, _ in self._views) + tuple(
                t for t, attrs in self._jax.items() if "at" in attrs)  # arrays, tracers
        names: set[str] = set()
        fields = False
        for table in (_BUILTIN_TYPES, self._jax):
            for base, attrs in table.items():
                if issubclass(cls, base):
                    names |= attrs
        for base, methods in self._views:
            if issubclass(cls, base):
                names |= methods
                fields = True
        rule = None if not names and not fields else (frozenset(names), fields)
        self._cache[cls] = rule
        return rule

    def getattr(self, obj: Any, name: Any, *default: Any) -> Any:
        if len(default) > 1:
            raise TypeError(f"getattr expected at most 3 arguments, got {2 + len(default)}")
        if not isinstance(name, str):
            raise TypeError("getattr(): attribute name must be string")
        try:
            return self._answer(obj, name)
        except AttributeError:
            if default:
                return default[0]
            raise

    def _answer(self, obj: Any, name: str) -> Any:
        if name.startswith("_") or name in NEVER:
            raise SandboxViolation(f"the attribute .{name} is not available to labeling "
                                   "functions")
        if isinstance(obj, Namespace):
            members = object.__getattribute__(obj, "_members")
            if name in members:
                return members[name]
            raise SandboxViolation(f"{object.__getattribute__(obj, '_label')}.{name} is not "
                                   "one of the numeric functions labeling functions may use")
        if isinstance(obj, (types.ModuleType, types.FunctionType, types.CodeType,
                            types.FrameType, types.TracebackType, type)):
            raise SandboxViolation(f"attributes of a {type(obj).__name__} are not available "
                                   f"to labeling functions (.{name})")
        rule = self._rule(type(obj))
        answered, fields = rule if rule is not None else (frozenset(), False)
        if name in answered:
            value = getattr(obj, name)
        elif fields and name in getattr(obj, "__dict__", ()):
            value = obj.__dict__[name]
            if not isinstance(value, self._data):
                raise SandboxViolation(f"{type(obj).__name__}.{name} holds a "
                                       f"{type(value).__name__}, not data")
        elif fields:
            raise AttributeError(f"{type(obj).__name__!r} object has no data field {name!r}")
        elif not _has_static(obj, name):  # not there at all: Python's own words
            raise AttributeError(f"{type(obj).__name__!r} object has no attribute {name!r}")
        else:
            raise SandboxViolation(f"{type(obj).__name__}.{name} is not available to "
                                   "labeling functions")
        if isinstance(value, types.ModuleType):
            raise SandboxViolation(f"{type(obj).__name__}.{name} is a module")
        return value

    def hasattr(self, obj: Any, name: Any) -> bool:
        try:
            self.getattr(obj, name)
        except AttributeError:
            return False
        return True

    def builtins(self) -> dict[str, Any]:
        safe = {n: getattr(builtins, n) for n in SAFE_BUILTINS if hasattr(builtins, n)}
        safe["getattr"], safe["hasattr"] = self.getattr, self.hasattr
        safe["__import__"] = _internal_import
        return safe


#: Packages whose C code imports its own helpers lazily while model code runs
#: (``ndarray.max`` imports ``numpy._core._methods``): C looks ``__import__`` up in the
#: running frame's builtins, which are the sandbox's.
_LAZY_PACKAGES = ("numpy.", "jax.", "jaxlib.")


def _internal_import(name, globals=None, locals=None, fromlist=(), level=0):
    """The sandbox's ``__import__``: a module numpy or JAX has already loaded, for their own
    lazy imports, and nothing else: no new import, no relative import, no ``from`` list
    (``from m import f`` would read ``f`` past the guard). What it returns is a module,
    whose attributes the guard never answers."""
    if level or fromlist or not isinstance(name, str) or not name.startswith(_LAZY_PACKAGES) \
            or name not in sys.modules:
        raise ImportError(f"labeling functions cannot import {name!r}")
    return builtins.__import__(name, globals, locals, fromlist, level)


def _has_static(obj: Any, name: str) -> bool:
    """Whether ``obj`` has ``name`` at all, looked up without running any of its code."""
    try:
        inspect.getattr_static(obj, name)
        return True
    except AttributeError:
        return False


class _GuardAttributes(ast.NodeTransformer):
    """``x.attr`` (a read) -> ``__larm_getattr__(x, "attr")``; stores are refused earlier."""

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        self.generic_visit(node)
        if not isinstance(node.ctx, ast.Load):
            raise SandboxViolation(f"line {node.lineno}: assignment to .{node.attr}")
        call = ast.Call(ast.Name(GUARD_NAME, ast.Load()), [node.value, ast.Constant(node.attr)],
                        [])
        return ast.copy_location(call, node)


def guard_tree(tree: ast.Module) -> ast.Module:
    """A copy of ``tree`` whose every attribute read goes through the guard."""
    import copy

    return ast.fix_missing_locations(_GuardAttributes().visit(copy.deepcopy(tree)))


def compile_guarded(tree: ast.Module, filename: str = "<labeling>") -> types.CodeType:
    """The only way model-written code is compiled: guarded, then compiled."""
    return compile(guard_tree(tree), filename, "exec")
