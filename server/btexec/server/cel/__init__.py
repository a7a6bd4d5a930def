"""CEL for btexec: celpy's interpreter behind a small interface, with btexec's fixes.

``compile_expression(text)`` parses once (when an operation is created) and returns an
:class:`Expression`; ``evaluate(variables)`` runs it over a mapping of blackboard keys to
already-converted celpy values (see ``cel_values.message_to_cel``).

What btexec adds to celpy 0.5.0 (see ../shared/notes/cel.md):

* Numbers compare across int, uint and double in both operand orders (``1 < 1.5``,
  ``count > 0.5``, ``x == 1.0``), also inside lists, maps and ``in``; values of different
  types are unequal rather than an error (CEL's heterogeneous equality). Mixed-type arithmetic
  (``1 + 1u``, ``1.5 + 1``) is an error, as the spec says, with a hint to convert.
* Short, human errors: "unknown blackboard key 'foo'", "no such field 'scroe' on
  pkg.PoseResult", "index 3 out of range for a list of size 3" — never the whole activation.
* Bounded cost (``cost.py``, ``estimate.py``): every evaluation pays, in cost units, for the
  nodes it evaluates and the sizes it builds, copies, traverses and compares; past the limit
  in force (:data:`MAX_COST` by default, "cel max cost", ``btexec serve --max-cel-cost``) it
  fails with :class:`CelCostError` naming the limit. At compile time the worst case is
  estimated from the sizes of literals (comprehension nesting multiplies, ``+`` costs its
  result's size) and an expression over the limit is refused with
  :class:`CelCostEstimateError`. ``evaluate`` may spend only :data:`INLINE_COST` (the event
  loop's share, a few ms); ``evaluate_async`` then continues in slices of 2 ms on the
  loop's thread (``slicing.py``: the loop runs what is due between slices) up to a deadline.
  Also at most
  :data:`MAX_COMPREHENSION_STEPS` comprehension steps per evaluation; expressions over
  :data:`MAX_EXPRESSION_LENGTH` characters or nested deeper than :data:`MAX_NESTING_DEPTH`
  are rejected at compile time; ``duration()`` parses its string with a linear-time pattern
  instead of celpy's exponential one; ``timestamp()`` strings are length-limited;
  ``matches()`` is RE2 (linear time), charged by text x pattern size; ``*``, ``/`` and ``%``
  take numbers only (Python would repeat strings and lists, or format strings). Unknown
  functions and malformed macros are compile errors (what a type checker would say;
  unchecked CEL makes them run-time errors, ``check=False``).
* Messages (``cel_values.MessageValue``) read absent fields as their defaults and answer
  ``has(m.f)`` from field presence; ``all``/``exists``/``exists_one`` follow CEL's error
  rules; comprehension variables shadow blackboard keys; ``0.0/0.0`` is NaN; string and
  bytes literals decode every CEL escape (celpy 0.5.0 drops some, and newlines in '''...''').
* A type provider (``types.py``, ``messages.py``): message literals
  (``btexec.v1.Pose{x: 1.0}``), message type values (``type(m) == btexec.v1.Pose``), enum
  constants and ``pkg.Enum(2)``, resolved against the default descriptor pool once, at
  compile time. Backtick-quoted field names
  (``quoted.py``), proto2 extensions by full name, the two-variable comprehensions and
  ``transformList``/``transformMap``/``transformMapEntry``; timestamps and durations to the
  nanosecond (``cel_values.NanoTimestamp``/``NanoDuration``). docs/cel.md is the user's view;
  ``tests/cel/conformance.py`` measures all of this against cel-spec.
* Blackboard keys must be CEL identifiers; a plain ``dict`` with dotted names ("a.b") is
  still resolved the celpy way (the conformance tests use that).
* Speed: literal conditions (``true``, ``false``, a bare key) skip celpy; the parse tree is
  compacted (pass-through grammar nodes removed) and literals pre-built at compile time;
  the variables mapping is read lazily, per name, never copied; ``&&``/``||`` short-circuit.

Engine choices: celpy's tree-walking interpreter (``InterpretedRunner`` subclass), never the
``CompiledRunner`` (module globals, no custom functions). One shared ``celpy.Environment``;
parsing goes token by token through lark's interactive parser (``parsing._parse``); evaluation
builds a fresh evaluator and activation per call and touches no shared mutable state, so it
is safe from any thread (btexec evaluates on the asyncio loop thread; a costly evaluation runs
in slices over a snapshot of the blackboard values it names). Parsing needs no lock either
(lark's parser keeps its state per parse); only creating an Environment takes one.
``celpy.Environment()`` calls ``sys.setrecursionlimit(2500)``; btexec creates it once and
keeps the higher of that and the limit already set.
"""

from btexec.server.cel.errors import (
    CelCompileError,
    CelCostError,
    CelCostEstimateError,
    CelError,
    CelEvaluationError,
    UnknownKeyError,
)
from btexec.server.cel.expressions import Expression
from btexec.server.cel.limits import (
    INLINE_COST,
    MAX_COMPREHENSION_STEPS,
    MAX_COST,
    MAX_EXPRESSION_LENGTH,
    MAX_NESTING_DEPTH,
    max_cost,
    set_max_cost,
)
from btexec.server.cel.parsing import compile_expression

__all__ = [
    "INLINE_COST",
    "MAX_COMPREHENSION_STEPS",
    "MAX_COST",
    "MAX_EXPRESSION_LENGTH",
    "MAX_NESTING_DEPTH",
    "CelCompileError",
    "CelCostError",
    "CelCostEstimateError",
    "CelError",
    "CelEvaluationError",
    "Expression",
    "UnknownKeyError",
    "compile_expression",
    "max_cost",
    "set_max_cost",
]
