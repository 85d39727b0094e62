"""User-defined effects (spec §3.2): a whitelist expression grammar, compiled into the plant kernel.

A user effect is a TOML table::

    [effect.aero_drag]
    physics = "air drag on the beam, quadratic in the hub rate"
    enters = "hub_torque"
    expression = "-c * theta_dot * abs(theta_dot)"
    params = { c = 0.001 }
    bounds = { c = [0.0, 1.0] }

The expression is read by a small tokenizer and a recursive-descent parser
(never Python's ``eval``): numbers, the parameters named in ``params``, the
state/input symbols of the rig kind, ``+ - * / **``, parentheses and the
functions ``sin cos tan exp log sqrt abs sign tanh min max``. Anything else
is refused with an :class:`~plant.errors.InputError` naming the token and its
position (1-based column).

The parsed tree is turned, with the parameter values substituted, into a
:class:`UserTerm`: flat node arrays that the flexible-arm kernel evaluates
with a small compiled tree walker (:func:`eval_node`). So the very same term
runs in the offline simulation, the simulated driver and the analysis.

Where a term enters (spec §3.1 ``enters``):

* ``hub_torque``: a generalised force (N m) added to the motor torque at the
  driven joint, inside the integrated dynamics (Lawson RK4 sub-steps);
* ``delivered_torque``: added to the commanded torque, once per sample, before
  the amplifier's clip (``torque_delivered = torque + expression``), held over
  the sample like the command;
* a measured channel (``theta``, ``theta_dot``, ``eps1`` …): added to the
  true value to give what the sensor reports (``measured = true + expression``).

Symbols (flexible arm): ``theta``, ``theta_dot`` (the measured, motor-side
hub angle and rate), ``torque`` (the command in a ``delivered_torque`` term,
the delivered torque held over the sample elsewhere), ``q1``…``qN`` and
``q1_dot``…``qN_dot`` (modal coordinates of the simulated model), ``eps1``…
(true surface strains, without gauge offsets), and ``t``, the time (s) on the
record's clock: 0 at the start of a simulation, the record's own ``t`` column in
the analysis (the kernel then carries a clock in its state, advanced exactly
inside each Runge–Kutta stage; ``plant.flexarm.kernel``). SCARA symbols parse,
but the SCARA kernel does not take user terms yet.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numba import njit

from plant.effects.base import EffectDef, ParamDef, constant
from plant.errors import InputError
from plant.tomlio import dumps_toml

FUNCTIONS = {"sin": 1, "cos": 1, "tan": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1, "sign": 1, "tanh": 1,
             "min": 2, "max": 2}
ARM_SYMBOLS = ("t", "theta", "theta_dot", "torque")
SCARA_SYMBOLS = ("t", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot", "tau1", "tau2", "f3")
_INDEXED = re.compile(r"^(q)([1-9][0-9]*)(_dot)?$|^(eps)([1-9][0-9]*)$")
ARM_ENTERS = ("hub_torque", "delivered_torque")
SCARA_ENTERS = ("joint1_torque", "joint2_torque", "joint3_force")
MAX_NODES = 512
MAX_DEPTH = 64


class EffectError(InputError):
    """A refused effect table or expression: the message, and the field (``expression``, ``enters``,
    ``params.c`` …), the offending token and its 1-based column where there is one (the dashboard's
    editor marks that field)."""

    def __init__(self, message: str, field: str | None = None, token: str | None = None,
                 column: int | None = None):
        super().__init__(message)
        self.field, self.token, self.column = field, token, column

    def to_json(self) -> dict:
        return {"field": self.field, "message": str(self), "token": self.token, "column": self.column}

# --------------------------------------------------------------------------- tokenizer
_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
                    r"|(?P<op>\*\*|[-+*/(),]))")


@dataclass(frozen=True)
class Token:
    kind: str   # "num", "name", "op", "end"
    text: str
    pos: int    # 0-based offset in the expression


def tokenize(text: str) -> list[Token]:
    """Split an expression into tokens; an unknown character is refused with its position."""
    if not isinstance(text, str):
        raise InputError(f"expression: expected a string, got {type(text).__name__}")
    out: list[Token] = []
    i = 0
    n = len(text)
    while i < n:
        if text[i].isspace():
            i += 1
            continue
        m = _TOKEN.match(text, i)
        if m is None or m.end() == i:
            raise EffectError(f"expression {text!r}: unexpected character {text[i]!r} at column {i + 1}",
                              "expression", text[i], i + 1)
        kind = m.lastgroup
        start = m.start(kind)
        out.append(Token(kind, m.group(kind), start))
        i = m.end()
    out.append(Token("end", "", n))
    return out


# --------------------------------------------------------------------------- parser
# Tree nodes (tuples, hashable): ("num", v) ("sym", name) ("par", name) ("neg", e)
# ("bin", op, l, r) with op in + - * / ** ; ("call", fn, (args…))


class _Parser:
    def __init__(self, text: str, params: frozenset[str], symbols: "SymbolSet"):
        self.text = text
        self.toks = tokenize(text)
        self.i = 0
        self.params = params
        self.symbols = symbols
        self.depth = 0

    def err(self, tok: Token, why: str) -> EffectError:
        what = "the end of the expression" if tok.kind == "end" else f"token {tok.text!r}"
        return EffectError(f"expression {self.text!r}: {what} at column {tok.pos + 1}: {why}", "expression",
                           tok.text or None, tok.pos + 1)

    @property
    def tok(self) -> Token:
        return self.toks[self.i]

    def take(self) -> Token:
        t = self.toks[self.i]
        self.i += 1
        return t

    def parse(self):
        if self.tok.kind == "end":
            raise self.err(self.tok, "the expression is empty")
        e = self.expr()
        if self.tok.kind != "end":
            raise self.err(self.tok, "expected an operator or the end of the expression")
        return e

    def _deeper(self):
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.err(self.tok, f"nested more than {MAX_DEPTH} levels deep")

    def expr(self):
        self._deeper()
        e = self.term()
        while self.tok.kind == "op" and self.tok.text in ("+", "-"):
            op = self.take().text
            e = ("bin", op, e, self.term())
        self.depth -= 1
        return e

    def term(self):
        e = self.unary()
        while self.tok.kind == "op" and self.tok.text in ("*", "/"):
            op = self.take().text
            e = ("bin", op, e, self.unary())
        return e

    def unary(self):
        if self.tok.kind == "op" and self.tok.text in ("-", "+"):
            op = self.take().text
            self._deeper()
            e = self.unary()
            self.depth -= 1
            return ("neg", e) if op == "-" else e
        return self.power()

    def power(self):
        base = self.atom()
        if self.tok.kind == "op" and self.tok.text == "**":
            self.take()
            self._deeper()
            ex = self.unary()  # right-associative, binds tighter than a unary minus on its left
            self.depth -= 1
            return ("bin", "**", base, ex)
        return base

    def atom(self):
        t = self.take()
        if t.kind == "num":
            v = float(t.text)
            if not math.isfinite(v):
                raise self.err(t, "the number is not finite")
            return ("num", v)
        if t.kind == "name":
            if self.tok.kind == "op" and self.tok.text == "(":
                if t.text not in FUNCTIONS:
                    raise self.err(t, f"unknown function; allowed: {', '.join(FUNCTIONS)}")
                self.take()
                args = [self.expr()]
                while self.tok.kind == "op" and self.tok.text == ",":
                    self.take()
                    args.append(self.expr())
                close = self.take()
                if close.kind != "op" or close.text != ")":
                    raise self.err(close, f"expected ')' closing {t.text}(")
                if len(args) != FUNCTIONS[t.text]:
                    raise self.err(t, f"{t.text} takes {FUNCTIONS[t.text]} argument(s), got {len(args)}")
                return ("call", t.text, tuple(args))
            if t.text in FUNCTIONS:
                raise self.err(t, f"{t.text} is a function: write {t.text}(...)")
            if t.text in self.params:
                return ("par", t.text)
            if self.symbols.allows(t.text):
                return ("sym", t.text)
            raise self.err(t, "unknown name; expected a parameter (" + (", ".join(sorted(self.params)) or "none")
                           + ") or a symbol (" + self.symbols.describe() + ")")
        if t.kind == "op" and t.text == "(":
            e = self.expr()
            close = self.take()
            if close.kind != "op" or close.text != ")":
                raise self.err(close, "expected ')'")
            return e
        raise self.err(t, "expected a number, a name, a function or '('")


@dataclass(frozen=True)
class SymbolSet:
    kind: str  # "flexible_arm" or "scara"

    def allows(self, name: str) -> bool:
        if self.kind == "scara":
            return name in SCARA_SYMBOLS
        return name in ARM_SYMBOLS or _INDEXED.match(name) is not None

    def describe(self) -> str:
        if self.kind == "scara":
            return ", ".join(SCARA_SYMBOLS)
        return ", ".join(ARM_SYMBOLS) + ", q1…qN, q1_dot…qN_dot, eps1…epsN"


def parse_expression(text: str, params=(), kind: str = "flexible_arm"):
    """The expression's tree (nested tuples); InputError naming the offending token and column."""
    if kind not in ("flexible_arm", "scara"):
        raise InputError(f"rig kind {kind!r}: expected flexible_arm or scara")
    return _Parser(text, frozenset(params), SymbolSet(kind)).parse()


def symbols_of(tree) -> set[str]:
    """The state/input symbols a tree uses."""
    tag = tree[0]
    if tag == "sym":
        return {tree[1]}
    if tag in ("num", "par"):
        return set()
    if tag == "neg":
        return symbols_of(tree[1])
    if tag == "bin":
        return symbols_of(tree[2]) | symbols_of(tree[3])
    return set().union(*(symbols_of(a) for a in tree[2]))


def unparse(tree) -> str:
    """The tree written back in the grammar (fully parenthesised where needed)."""
    tag = tree[0]
    if tag == "num":
        return f"{tree[1]:.12g}"
    if tag in ("sym", "par"):
        return tree[1]
    if tag == "neg":  # parenthesised whole: as the base of ** a bare "-x ** y" would read as -(x ** y)
        return f"(-({unparse(tree[1])}))"
    if tag == "bin":
        return f"({unparse(tree[2])} {tree[1]} {unparse(tree[3])})"
    return f"{tree[1]}(" + ", ".join(unparse(a) for a in tree[2]) + ")"


# --------------------------------------------------------------------------- numpy evaluation
_NP = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log, "sqrt": np.sqrt,
       "abs": np.abs, "sign": np.sign, "tanh": np.tanh, "min": np.minimum, "max": np.maximum}


def evaluate(tree, env: Mapping[str, Any], params: Mapping[str, float] | None = None):
    """Evaluate a tree over numpy arrays: ``env`` maps symbols, ``params`` parameters (a reference, not the kernel)."""
    params = params or {}
    tag = tree[0]
    if tag == "num":
        return tree[1]
    if tag == "par":
        return params[tree[1]]
    if tag == "sym":
        return env[tree[1]]
    if tag == "neg":
        return -evaluate(tree[1], env, params)
    if tag == "bin":
        a, b = evaluate(tree[2], env, params), evaluate(tree[3], env, params)
        with np.errstate(all="ignore"):
            return {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "**": np.power}[tree[1]](a, b)
    with np.errstate(all="ignore"):
        return _NP[tree[1]](*(evaluate(a, env, params) for a in tree[2]))


# --------------------------------------------------------------------------- kernel form
# node opcodes
OP_NUM, OP_SYM, OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_POW, OP_NEG = range(8)
_FN_CODES = {name: 10 + i for i, name in enumerate(FUNCTIONS)}
_BIN_CODES = {"+": OP_ADD, "-": OP_SUB, "*": OP_MUL, "/": OP_DIV, "**": OP_POW}
_BINARY = (OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_POW, _FN_CODES["min"], _FN_CODES["max"])
assert _FN_CODES["min"] == 19 and _FN_CODES["max"] == 20 and _FN_CODES["tanh"] == 18  # eval_node's codes
# symbol codes (flexible arm)
S_THETA, S_THETA_DOT, S_TORQUE, S_TIME = 0, 1, 2, 3
S_Q, S_QDOT, S_EPS = 1000, 2000, 3000
S_STATE = 4000  # x[code − S_STATE]: what S_TIME becomes once the kernel's layout (its clock slot) is known
# targets
T_HUB, T_DELIVERED, T_CHANNEL = 0, 1, 10   # channel c: T_CHANNEL + c (0 θ, 1 θ̇, 2 + k ε_k)


@dataclass(frozen=True)
class UserTerm:
    """A user term ready for the arm kernel: flat tree (op, a, b, value) rooted at ``root``, and its target.

    Hashable (a field of :class:`~plant.effects.base.ArmTruth`). ``label`` names it in messages.
    """

    label: str
    target: int
    op: tuple[int, ...]
    a: tuple[int, ...]
    b: tuple[int, ...]
    value: tuple[float, ...]
    root: int


def _symbol_code(name: str, rig) -> int:
    if name == "theta":
        return S_THETA
    if name == "theta_dot":
        return S_THETA_DOT
    if name == "torque":
        return S_TORQUE
    if name == "t":
        return S_TIME
    m = _INDEXED.match(name)
    if m.group(1):
        i = int(m.group(2))
        n = rig.model.modes
        if i > n:
            raise EffectError(f"symbol {name!r}: the rig's model has {n} bending modes (q1…q{n})", "expression", name)
        return (S_QDOT if m.group(3) else S_Q) + i - 1
    k = int(m.group(5))
    ng = len(rig.gauges.positions)
    if k > ng:
        raise EffectError(f"symbol {name!r}: the rig has {ng} strain gauges (eps1…eps{ng})", "expression", name)
    return S_EPS + k - 1


def target_code(enters: str, rig) -> int:
    if enters == "hub_torque":
        return T_HUB
    if enters == "delivered_torque":
        return T_DELIVERED
    chans = ("theta", "theta_dot") + tuple(f"eps{k + 1}" for k in range(len(rig.gauges.positions)))
    if enters in chans:
        return T_CHANNEL + chans.index(enters)
    raise EffectError(f"enters = {enters!r}: expected hub_torque, delivered_torque or a measured channel "
                      f"({', '.join(chans)})", "enters", enters)


def compile_term(tree, params: Mapping[str, float], enters: str, rig, label: str) -> UserTerm:
    """The kernel form of a tree with its parameter values substituted."""
    if rig.kind != "flexible_arm":
        raise EffectError(f"effect {label!r}: user terms are simulated on the flexible arm only "
                          "(the SCARA kernel takes none yet)", "enters")
    op, a, b, val = [], [], [], []

    def emit(o, ia=0, ib=0, v=0.0) -> int:
        op.append(o)
        a.append(ia)
        b.append(ib)
        val.append(float(v))
        if len(op) > MAX_NODES:
            raise EffectError(f"effect {label!r}: expression longer than {MAX_NODES} nodes", "expression")
        return len(op) - 1

    def walk(t) -> int:
        tag = t[0]
        if tag == "num":
            return emit(OP_NUM, v=t[1])
        if tag == "par":
            return emit(OP_NUM, v=params[t[1]])
        if tag == "sym":
            return emit(OP_SYM, ia=_symbol_code(t[1], rig))
        if tag == "neg":
            return emit(OP_NEG, walk(t[1]))
        if tag == "bin":
            left = walk(t[2])
            return emit(_BIN_CODES[t[1]], left, walk(t[3]))
        args = [walk(x) for x in t[2]]
        return emit(_FN_CODES[t[1]], args[0], args[1] if len(args) > 1 else 0)

    root = walk(tree)
    return UserTerm(label, target_code(enters, rig), tuple(op), tuple(a), tuple(b), tuple(val), root)


def uses_time(terms) -> bool:
    """Does any of these terms read the time ``t``? (The kernel then carries a clock in its state.)"""
    return any(o == OP_SYM and x == S_TIME for t in terms for o, x in zip(t.op, t.a))


def pack_terms(terms, clock: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                np.ndarray]:
    """Concatenate terms into kernel arrays: op, a, b (int64), value (float64), roots, targets (int64).

    ``clock``: the state slot holding the time (s) in the kernel's layout; ``t`` reads it.
    """
    op, a, b, val, roots, tg = [0], [0], [0], [0.0], [], []
    for t in terms:
        off = len(op)
        for o, x, y, v in zip(t.op, t.a, t.b, t.value):
            op.append(o)
            if o == OP_SYM and x == S_TIME:
                if clock < 0:
                    raise InputError(f"effect {t.label!r}: uses t, but the kernel was built without a clock")
                x = S_STATE + clock
            # child indices move with the block; a symbol code or a unary's unused slot stays as is
            a.append(x if o == OP_SYM else x + off)
            b.append(y + off if (o in _BINARY) else 0)
            val.append(v)
        roots.append(t.root + off)
        tg.append(t.target)
    return (np.array(op, np.int64), np.array(a, np.int64), np.array(b, np.int64), np.array(val, np.float64),
            np.array(roots, np.int64), np.array(tg, np.int64))


@njit(cache=True, _nrt=False)
def _symbol(code, x, nz, jm, iu, C_eps):
    if code >= 4000:
        return x[code - 4000]
    if code == 0:
        return x[jm]
    if code == 1:
        return x[nz + jm]
    if code == 2:
        return x[iu]
    if code >= 3000:
        k = code - 3000
        s = 0.0
        for i in range(C_eps.shape[1]):
            s += C_eps[k, i] * x[1 + i]
        return s
    if code >= 2000:
        return x[nz + 1 + code - 2000]
    return x[1 + code - 1000]


@njit(cache=True, _nrt=False)
def eval_node(i, op, a, b, val, x, nz, jm, iu, C_eps):
    """Value of node ``i`` of a packed term at state x (recursive walk; no allocation)."""
    o = op[i]
    if o == 0:
        return val[i]
    if o == 1:
        return _symbol(a[i], x, nz, jm, iu, C_eps)
    u = eval_node(a[i], op, a, b, val, x, nz, jm, iu, C_eps)
    if o == 7:
        return -u
    if o == 10:
        return math.sin(u)
    if o == 11:
        return math.cos(u)
    if o == 12:
        return math.tan(u)
    if o == 13:
        return math.exp(min(u, 700.0))
    if o == 14:
        return math.log(u) if u > 0.0 else (-math.inf if u == 0.0 else math.nan)
    if o == 15:
        return math.sqrt(u) if u >= 0.0 else math.nan
    if o == 16:
        return abs(u)
    if o == 17:
        return 1.0 if u > 0.0 else (-1.0 if u < 0.0 else 0.0)
    if o == 18:
        return math.tanh(u)
    w = eval_node(b[i], op, a, b, val, x, nz, jm, iu, C_eps)
    if o == 2:
        return u + w
    if o == 3:
        return u - w
    if o == 4:
        return u * w
    if o == 5:
        return u / w if w != 0.0 else (math.nan if u == 0.0 else math.copysign(math.inf, u) * math.copysign(1.0, w))
    if o == 6:
        if u < 0.0 and w != math.floor(w):
            return math.nan
        if u == 0.0 and w < 0.0:
            return math.inf
        return u ** w
    if o == 19:
        return min(u, w)
    if o == 20:
        return max(u, w)
    return math.nan




# --------------------------------------------------------------------------- user effect files
@dataclass(frozen=True)
class UserEffect:
    """One ``[effect.NAME]`` table, parsed and checked."""

    name: str
    physics: str
    enters: str
    expression: str
    tree: tuple
    params: Mapping[str, float]           # initial values
    bounds: Mapping[str, tuple[float, float]]
    kind: str = "flexible_arm"
    source: str = ""

    @property
    def id(self) -> str:
        return f"user:{self.name}"

    def term(self, values: Mapping[str, float], rig) -> UserTerm:
        return compile_term(self.tree, values, self.enters, rig, self.id)

    @property
    def definition(self) -> EffectDef:
        """The plant-side effect (same interface as the built-ins)."""
        ue = self

        def apply(truth, p, rig):
            return replace(truth, user_terms=tuple(truth.user_terms) + (ue.term(p, rig),))

        pdefs = tuple(ParamDef(k, "SI", constant(*ue.bounds[k]), doc=f"initial {ue.params[k]:g}")
                      for k in ue.params)
        return EffectDef(id=self.id, kinds=(self.kind,), params=pdefs, apply=apply,
                         physics=self.physics or f"user effect: {self.expression} into {self.enters}")


_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")


def _number(where: str, v, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise EffectError(f"{where} = {v!r}: expected a finite number", field)
    return float(v)


def user_effect(name: str, table: Mapping[str, Any], kind: str = "flexible_arm", source: str = "") -> UserEffect:
    """Check one effect table (spec §3.2) and parse its expression."""
    where = f"{source + ': ' if source else ''}effect.{name}"
    if not _NAME.match(name):
        raise EffectError(f"{where}: the name must start with a letter and hold letters, digits or '_'", "name")
    if not isinstance(table, Mapping):
        raise InputError(f"{where}: expected a table")
    known = {"physics", "enters", "expression", "params", "bounds"}
    for k in table:
        if k not in known:
            raise EffectError(f"{where}.{k}: unknown key; expected {', '.join(sorted(known))}", k)
    for k in ("enters", "expression"):
        if not isinstance(table.get(k), str) or not table[k].strip():
            raise EffectError(f"{where}.{k}: missing or not a string", k)
    physics = table.get("physics", "")
    if not isinstance(physics, str):
        raise EffectError(f"{where}.physics: expected a string", "physics")
    enters = table["enters"].strip()
    allowed = ARM_ENTERS if kind == "flexible_arm" else SCARA_ENTERS
    chan = re.compile(r"^(theta|theta_dot|eps[1-9][0-9]*)$" if kind == "flexible_arm"
                      else r"^(theta1|theta2|d3|theta1_dot|theta2_dot|d3_dot)$")
    if enters not in allowed and not chan.match(enters):
        raise EffectError(f"{where}.enters = {enters!r}: expected {', '.join(allowed)} or a measured channel",
                          "enters", enters)
    params = table.get("params", {})
    if not isinstance(params, Mapping):
        raise EffectError(f"{where}.params: expected a table of initial values", "params")
    pv = {}
    for k, v in params.items():
        if not _NAME.match(k) or SymbolSet(kind).allows(k) or k in FUNCTIONS:
            why = ("a symbol of the grammar" if SymbolSet(kind).allows(k) else "a function" if k in FUNCTIONS
                   else "not an identifier")
            raise EffectError(f"{where}.params.{k}: {k!r} is not a usable parameter name ({why})", f"params.{k}", k)
        pv[k] = _number(f"{where}.params.{k}", v, f"params.{k}")
    bounds = table.get("bounds", {})
    if not isinstance(bounds, Mapping):
        raise EffectError(f"{where}.bounds: expected a table of [low, high] pairs", "bounds")
    bv = {}
    for k, v in bounds.items():
        if k not in pv:
            raise EffectError(f"{where}.bounds.{k}: no parameter {k!r} in params", f"bounds.{k}", k)
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise EffectError(f"{where}.bounds.{k} = {v!r}: expected [low, high]", f"bounds.{k}")
        lo, hi = (_number(f"{where}.bounds.{k}[0]", v[0], f"bounds.{k}"),
                  _number(f"{where}.bounds.{k}[1]", v[1], f"bounds.{k}"))
        if not lo < hi:
            raise EffectError(f"{where}.bounds.{k} = {list(v)!r}: low must be below high", f"bounds.{k}")
        if not lo <= pv[k] <= hi:
            raise EffectError(f"{where}.params.{k} = {pv[k]:g}: outside its bounds [{lo:g}, {hi:g}]", f"params.{k}")
        bv[k] = (lo, hi)
    for k in pv:
        if k not in bv:
            raise EffectError(f"{where}.bounds.{k}: missing; every parameter needs [low, high] (they bound the fit)",
                              f"bounds.{k}")
    tree = parse_expression(table["expression"], pv, kind)
    return UserEffect(name, physics, enters, table["expression"], tree, pv, bv, kind, source)


def load_effects(text: str, kind: str = "flexible_arm", source: str = "") -> list[UserEffect]:
    """Every ``[effect.NAME]`` of a TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source or 'effect file'}: not valid TOML: {exc}") from None
    for k in doc:
        if k != "effect":
            raise InputError(f"{source or 'effect file'}: unknown table [{k}]; expected [effect.NAME]")
    tables = doc.get("effect")
    if not isinstance(tables, Mapping) or not tables:
        raise InputError(f"{source or 'effect file'}: no [effect.NAME] table")
    return [user_effect(n, t, kind, source) for n, t in tables.items()]


def load_effect_file(path: str | Path, kind: str = "flexible_arm") -> list[UserEffect]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--effects {path}: cannot read: {exc.strerror or exc}") from None
    return load_effects(text, kind, str(path))


def term_effect(name: str, expression: str, enters: str, physics: str, scale: float,
                bound: float) -> UserEffect:
    """A one-coefficient effect ``c * (expression)`` (the term search's candidates)."""
    table = {"physics": physics, "enters": enters, "expression": f"c * ({expression})",
             "params": {"c": 0.0}, "bounds": {"c": [-bound, bound]}}
    ue = user_effect(name, table)
    return replace(ue, params={"c": scale})


# --------------------------------------------------------------------------- writing, rig files
def effect_table(ue: UserEffect, values: Mapping[str, float] | None = None) -> dict:
    """The ``[effect.NAME]`` table of ``ue`` (spec §3.2), with ``values`` (fitted ones) as the initial values.

    A value outside the bounds is clipped into them, so the table always loads again.
    """
    vals = dict(ue.params)
    for k, v in (values or {}).items():
        if k in vals:
            lo, hi = ue.bounds[k]
            vals[k] = min(max(float(v), lo), hi)
    out: dict = {}
    if ue.physics:
        out["physics"] = ue.physics
    out.update(enters=ue.enters, expression=ue.expression, params=vals,
               bounds={k: [float(lo), float(hi)] for k, (lo, hi) in ue.bounds.items()})
    return out


def dumps_effects(effects, values: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """A user effect file's TOML text holding ``effects`` (``values``: id → parameters to start from)."""
    values = values or {}
    lines = []
    for ue in effects:
        body = dumps_toml({"t": effect_table(ue, values.get(ue.id))}).split("\n", 1)[1]
        lines.append(f"[effect.{ue.name}]\n{body}")
    return "\n".join(lines)


RIG_TABLE = "effect"  # a rig file's [effect.NAME] tables: user effects stored with a rig version


def rig_effects(rig) -> list[UserEffect]:
    """The user effects a rig file carries (its ``[effect.NAME]`` tables, kept in ``rig.extras``), checked.

    A rig version saved from the dashboard holds the effects fitted on a session, their fitted values
    as the initial ones; every analysis of that rig starts from them (``analysis.api.analyze``).
    """
    tables = rig.extras.get(RIG_TABLE) if rig.extras else None
    if not tables:
        return []
    if not isinstance(tables, Mapping):
        raise EffectError(f"rig {rig.name!r}: [{RIG_TABLE}] must hold [effect.NAME] tables", "name")
    return [user_effect(n, t, rig.kind, source=f"rig {rig.name}") for n, t in tables.items()]


def check_on_rig(ue: UserEffect, rig) -> UserTerm:
    """Refuse what parses but cannot run on ``rig`` (a mode or gauge it lacks, ``t`` …): compile it."""
    if rig.kind != ue.kind:
        raise EffectError(f"effect {ue.id!r} is written for a {ue.kind} rig, not for {rig.name!r} ({rig.kind})",
                          "enters")
    return ue.term(ue.params, rig)


def merge_effects(*groups) -> list[UserEffect]:
    """User effects of several sources in order, a later one replacing an earlier one of the same name."""
    out: dict[str, UserEffect] = {}
    for g in groups:
        for ue in g:
            out.pop(ue.name, None)
            out[ue.name] = ue
    return list(out.values())
