"""compile_expression: parse once under a lock, check, pre-build literals, pick a fast path."""

from __future__ import annotations

import re
import sys
import threading

import celpy
import lark
from btexec.server.cel import limits
from btexec.server.cel.checks import _check
from btexec.server.cel.cost import number
from btexec.server.cel.errors import CelCompileError, CelCostEstimateError, detach
from btexec.server.cel.estimate import estimate
from btexec.server.cel.evaluator import _Runner
from btexec.server.cel.expressions import Expression, _Compiled, _Constant, _Key
from btexec.server.cel.limits import MAX_EXPRESSION_LENGTH, MAX_NESTING_DEPTH
from btexec.server.cel.literals import _literals
from btexec.server.cel.pacing import collector_paused, paced
from btexec.server.cel.quoted import restore, unquote
from btexec.server.cel.tree import Tree, _compact, _depth, subtrees
from btexec.server.cel.types import resolve_names
from btexec.v1.cel_names import CEL_RESERVED
from celpy import celtypes
from celpy.celparser import CELParseError, CELParser

_LOCK = threading.Lock()
_ENVIRONMENTS: dict[str | None, celpy.Environment] = {}


def _environment(container: str | None) -> celpy.Environment:
    environment = _ENVIRONMENTS.get(container)
    if environment is None:
        limit = sys.getrecursionlimit()
        environment = celpy.Environment(
            package=container,
            annotations={
                "google.protobuf.Timestamp": celtypes.TimestampType,
                "google.protobuf.Duration": celtypes.DurationType,
            },
        )
        sys.setrecursionlimit(max(limit, sys.getrecursionlimit()))
        _ENVIRONMENTS[container] = environment
    return environment


def _parse(environment: celpy.Environment, text: str) -> Tree:
    """``environment.compile(text)``, token by token, pausing as it goes (``pacing.py``).

    celpy's parse is one call into lark that takes ~0.1 ms per token: 0.3 s for 4 KB. Lark's
    interactive parser runs the same lexer and LALR tables one token at a time.
    """
    lark_parser = CELParser.CEL_PARSER
    if lark_parser is None:  # never: the environment built it
        return environment.compile(text)
    try:
        interactive = lark_parser.parse_interactive(text)
        last = None
        for token in paced(interactive.iter_parse(), every=2):
            last = token
        return interactive.feed_eof(last)  # type: ignore[no-untyped-call, no-any-return]  # lark is untyped
    except (lark.exceptions.UnexpectedToken, lark.exceptions.UnexpectedCharacters) as ex:
        raise CELParseError(
            ex.get_context(text), *ex.args, line=ex.line, column=ex.column
        ) from None
    except (lark.exceptions.LexError, lark.exceptions.ParseError) as ex:
        raise CELParseError(ex.args[0].splitlines()[0], *ex.args) from None


def _syntax_message(error: CELParseError) -> str:
    cause = error.__context__
    detail = "invalid syntax"
    if isinstance(cause, lark.exceptions.UnexpectedToken):
        token = cause.token
        if token.type == "$END":
            detail = "unexpected end of expression"
        else:
            detail = f"unexpected {str(token)[:40]!r}"
    elif isinstance(cause, lark.exceptions.UnexpectedCharacters):
        detail = f"unexpected character {cause.char!r}"
    elif error.args and isinstance(error.args[0], str) and error.line is None:
        detail = error.args[0].splitlines()[0][:120]
    if error.line is not None and error.column is not None:
        return f"syntax error at line {error.line}, column {error.column}: {detail}"
    return f"syntax error: {detail}"


_IDENTIFIER = re.compile(r"[_a-zA-Z][_a-zA-Z0-9]*")
_RESERVED = CEL_RESERVED  # one list for the client (key names) and the engine


def compile_expression(
    text: str, *, container: str | None = None, check: bool = True, max_cost: int | None = None
) -> Expression:
    """Compiles CEL ``text``; raises :class:`CelCompileError` with the position of the problem.

    The worst case is estimated (``estimate.py``); over ``max_cost`` (default: the limit in
    force, ``limits.max_cost()``) the expression is refused with :class:`CelCostEstimateError`,
    and that limit is also what evaluating it may spend.

    ``check`` runs btexec's static checks (what a type checker would reject: unknown
    functions, has() without a field selection, malformed macros). ``check=False`` leaves
    them to run time, as unchecked CEL does (conformance tests marked ``disable_check``).
    ``container`` is CEL's namespace for name resolution (btexec conditions do not use it).
    """
    if not isinstance(text, str):
        raise CelCompileError(f"an expression must be a string, not {type(text).__name__}")
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise CelCompileError(
            f"expression is {len(text)} characters long; the limit is {MAX_EXPRESSION_LENGTH}"
        )
    stripped = text.strip()
    if not stripped:
        raise CelCompileError("expression is empty", text)
    if container is None and stripped in ("true", "false"):
        return _Constant(text, stripped == "true")
    with collector_paused():  # parsing allocates a lot; a collection would hold the loop
        try:
            return _compile(text, stripped, container, check, max_cost)
        except CelCompileError as error:  # its frames would keep the parse tree (errors.py)
            detach(error)
            raise


def _compile(
    text: str, stripped: str, container: str | None, check: bool, max_cost: int | None
) -> Expression:
    with _LOCK:  # never held across a pause: sliced compiles share the loop's thread
        environment = _environment(container)
    try:
        source, quoted = unquote(text)
        ast = _parse(environment, source)
        if quoted:
            restore(ast, quoted)
    except CelCompileError as ex:
        raise CelCompileError(ex.message, text) from None
    except CELParseError as ex:
        raise CelCompileError(_syntax_message(ex), text) from None
    except (lark.exceptions.LarkError, RecursionError) as ex:
        raise CelCompileError(f"syntax error: {str(ex)[:120]}", text) from None
    try:
        ast = _compact(ast)
        compacted = _depth(ast)
        if compacted > MAX_NESTING_DEPTH:
            raise CelCompileError(
                f"expression nests too deeply ({compacted} levels, limit {MAX_NESTING_DEPTH})"
            )
        resolved = resolve_names(ast, container)
        if check:
            _check(ast, resolved)
        literals = _literals(ast)
    except CelCompileError as ex:
        raise CelCompileError(ex.message, text) from None
    limit = limits.max_cost() if max_cost is None else max_cost
    worst = estimate(ast, literals, give_up_above=limit)
    if worst.cost > limit:
        raise CelCostEstimateError(
            f"CEL cost estimate {number(worst.cost)} exceeds the limit {number(limit)}"
            " (cel max cost)",
            worst.cost,
            limit,
        )
    runner = _Runner(environment, ast, literals, worst.nodes, worst.step_costs, resolved)
    names = frozenset(str(n.children[0]) for n in subtrees(ast) if n.data == "ident")
    compiled = _Compiled(text, runner, worst.cost, limit, names)
    if container is None and _IDENTIFIER.fullmatch(stripped) and stripped not in _RESERVED:
        return _Key(text, stripped, compiled)
    return compiled
