"""The user-effect expression grammar (spec §3.2): whitelist, no eval, errors that name the token."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from plant.effects.user import evaluate, load_effects, parse_expression, tokenize, unparse
from plant.errors import InputError

ENV = {"theta": 0.3, "theta_dot": -1.7, "torque": 0.25, "q1": 1e-3, "q2_dot": 0.02, "eps3": 2e-5, "eps2": -1e-5, "t": 1.5}


def val(text, params=None):
    return evaluate(parse_expression(text, tuple(params or ())), ENV, params)


@pytest.mark.parametrize("text, expected", [
    ("-c * theta_dot * abs(theta_dot)", -0.006 * -1.7 * 1.7),
    ("2 ** 3 ** 2", 2.0 ** 9),            # right-associative
    ("-2 ** 2", -4.0),                    # ** binds tighter than unary minus (Python's rule)
    ("1 - 2 - 3", -4.0),                  # left-associative
    ("8 / 4 / 2", 1.0),
    ("min(theta, torque) + max(1, 2e0)", 0.25 + 2.0),
    ("sign(theta_dot) * exp(-abs(theta_dot) / 0.1)", -math.exp(-17.0)),
    ("sin(24*theta) + cos(theta) + tanh(q1) + sqrt(4) + log(1) + tan(0)", math.sin(7.2) + math.cos(0.3)
     + math.tanh(1e-3) + 2.0),
    ("q2_dot * eps3 + .5e-1", 0.02 * 2e-5 + 0.05),
    ("c * sin(6.283185307179586 * 0.5 * t) * exp(-t / 2)", 0.006 * math.sin(math.pi * 1.5) * math.exp(-0.75)),
    ("t ** 2 - t", 1.5**2 - 1.5),
])
def test_values_against_python_arithmetic(text, expected):
    assert val(text, {"c": 0.006}) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("text, token", [
    ("__import__('os')", "_"), ("theta.real", "."), ("lambda", "lambda"), ("pow(theta, 2)", "pow"),
    ("theta theta", "theta"), ("sin theta", "sin"), ("(theta", "end"), ("theta +", "end"), ("", "end"),
    ("x * theta", "x"), ("theta ** ", "end"), ("min(theta)", "min"), ("abs(1, 2)", "abs"), ("3 $ 4", "$"),
    ("theta_ddot", "theta_ddot"), ("q0", "q0"), ("1e999", "1e999"),
])
def test_refusals_name_the_token_and_column(text, token):
    with pytest.raises(InputError) as err:
        parse_expression(text, ("c",))
    msg = str(err.value)
    assert "column" in msg
    if token == "end":
        assert "end of the expression" in msg
    else:
        assert repr(token)[1:-1] in msg


_ATOMS = st.sampled_from(["theta", "theta_dot", "torque", "q1", "eps2", "c", "2", "0.5", "1e-3", "t"])


@st.composite
def _expr(draw, depth=0):
    if depth > 3 or draw(st.booleans()):
        return draw(_ATOMS)
    kind = draw(st.sampled_from(["bin", "neg", "call", "paren"]))
    if kind == "bin":
        return f"{draw(_expr(depth + 1))} {draw(st.sampled_from(['+', '-', '*', '/', '**']))} {draw(_expr(depth + 1))}"
    if kind == "neg":
        return f"-{draw(_expr(depth + 1))}"
    if kind == "call":
        fn = draw(st.sampled_from(["sin", "cos", "abs", "sign", "tanh", "exp", "min", "max"]))
        args = [draw(_expr(depth + 1))] * (2 if fn in ("min", "max") else 1)
        return f"{fn}({', '.join(args)})"
    return f"({draw(_expr(depth + 1))})"


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.characters(codec="utf-8"), max_size=40))
def test_no_input_crashes_the_parser(text):
    """Any text either parses or raises InputError naming a token (or the end) and a column."""
    try:
        parse_expression(text, ("c",))
    except InputError as exc:
        msg = str(exc)
        assert re.search(r"column \d+", msg) or "expected a string" in msg
        assert "token" in msg or "character" in msg or "end of the expression" in msg


@settings(max_examples=200, deadline=None)
@given(_expr())
def test_generated_expressions_parse_and_round_trip(text):
    tree = parse_expression(text, ("c",))
    again = parse_expression(unparse(tree), ("c",))
    a = evaluate(tree, ENV, {"c": 0.7})
    b = evaluate(again, ENV, {"c": 0.7})
    assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-300)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(["theta", "c", "(", ")", "+", "*", "**", "-", ",", "sin", "2", "zz", "@", "1.5"]),
                max_size=12))
def test_token_soup_is_refused_or_parsed(tokens):
    text = " ".join(tokens)
    try:
        parse_expression(text, ("c",))
    except InputError as exc:
        assert "column" in str(exc)


def test_unparse_keeps_a_negative_base_of_a_power():
    """``(-x) ** y`` written back must not become ``-(x ** y)`` (** binds tighter than a unary minus)."""
    tree = parse_expression("(--theta) ** theta")
    assert parse_expression(unparse(tree)) == tree
    assert np.isnan(evaluate(parse_expression(unparse(parse_expression("(-theta) ** theta"))), ENV))


def test_tokenizer_positions():
    toks = tokenize("c*theta_dot ** 2")
    assert [(t.kind, t.text, t.pos) for t in toks] == [
        ("name", "c", 0), ("op", "*", 1), ("name", "theta_dot", 2), ("op", "**", 12), ("num", "2", 15), ("end", "", 16)]


def test_effect_file_checks():
    ues = load_effects('[effect.aero_drag]\nphysics = "drag"\nenters = "hub_torque"\n'
                       'expression = "-c * theta_dot * abs(theta_dot)"\nparams = { c = 0.001 }\n'
                       'bounds = { c = [0.0, 1.0] }\n')
    assert ues[0].id == "user:aero_drag" and ues[0].params == {"c": 0.001}
    with pytest.raises(InputError, match=r"effect.x.params.c = 2: outside its bounds"):
        load_effects('[effect.x]\nenters = "hub_torque"\nexpression = "c"\nparams = {c = 2}\nbounds = {c = [0, 1]}\n')
    with pytest.raises(InputError, match=r"token 'b' at column 3"):
        load_effects('[effect.x]\nenters = "hub_torque"\nexpression = "c*b"\nparams = {c = 0}\nbounds = {c = [0, 1]}\n')
    with pytest.raises(InputError, match=r"unknown table \[rig\]"):
        load_effects('[rig]\nname = "x"\n')
    with pytest.raises(InputError, match="not valid TOML"):
        load_effects('[effect.x\n')


# --------------------------------------------------------------------------- the compiled walker, with t
_KERNEL_ATOMS = st.sampled_from(["theta", "theta_dot", "torque", "q1", "q2_dot", "eps2", "c", "2", "0.5", "t"])


@st.composite
def _kexpr(draw, depth=0):
    if depth > 3 or draw(st.booleans()):
        return draw(_KERNEL_ATOMS)
    kind = draw(st.sampled_from(["bin", "neg", "call"]))
    if kind == "bin":
        return f"({draw(_kexpr(depth + 1))}) {draw(st.sampled_from(['+', '-', '*', '/']))} ({draw(_kexpr(depth + 1))})"
    if kind == "neg":
        return f"-({draw(_kexpr(depth + 1))})"
    fn = draw(st.sampled_from(["sin", "cos", "abs", "sign", "tanh", "min", "max"]))
    args = [draw(_kexpr(depth + 1)) for _ in range(2 if fn in ("min", "max") else 1)]
    return f"{fn}({', '.join(args)})"


@pytest.fixture(scope="module")
def arm_rig():
    from plant.rig import load_rig

    return load_rig("flexarm-default")


@settings(max_examples=120, deadline=None)
@given(_kexpr(), st.floats(-50.0, 50.0), st.floats(-1.0, 1.0), st.floats(0.0, 600.0))
def test_kernel_walker_agrees_with_the_tree_at_any_time(arm_rig, text, theta_dot, theta, t):
    """The compiled tree walker (what the simulator and the analysis run) gives what the tree means,
    ``t`` read from the kernel's clock slot: the same value as numpy's evaluation of the parsed tree."""
    from dataclasses import replace as dc_replace

    from plant.effects.base import ArmTruth
    from plant.effects.user import compile_term, eval_node, symbols_of
    from plant.flexarm import kernel as ak

    tree = parse_expression(text, ("c",))
    term = compile_term(tree, {"c": 0.7}, "hub_torque", arm_rig, "user:prop")
    plant = ak.build_arm_plant(arm_rig, dc_replace(ArmTruth(), user_terms=(term,)))
    assert (plant.clock >= 0) == ("t" in symbols_of(tree))   # a clock only for a term that reads it
    P = plant.params
    nz, jm, iu = int(P.ip[ak.I_NZ]), int(P.ip[ak.I_JMEAS]), int(P.ip[ak.I_U])
    x = plant.initial_state(theta=theta, theta_dot=theta_dot, q=[2e-3, -1e-3], q_dot=[0.05, -0.3], t=t)
    x[iu] = 0.4
    env = {"theta": theta, "theta_dot": theta_dot, "torque": 0.4, "q1": 2e-3, "q2_dot": -0.3, "t": t,
           "eps2": float(P.C_eps[1] @ x[1:1 + plant.model.n_modes])}
    want = evaluate(tree, env, {"c": 0.7})
    got = eval_node(int(P.uroot[0]), P.uop, P.ua, P.ub, P.uval, x, nz, jm, iu, P.C_eps)
    if np.isfinite(want) and abs(want) < 1e200:
        assert got == pytest.approx(float(want), rel=1e-9, abs=1e-12)
