"""btexec's bounds on CEL: expression size and nesting, comprehension steps."""

from __future__ import annotations

MAX_EXPRESSION_LENGTH = 4096
"""Longest expression text accepted (characters); conditions are one-liners."""

MAX_NESTING_DEPTH = 400
"""Deepest (compacted) parse tree accepted; keeps evaluation well inside the recursion limit."""

MAX_COMPREHENSION_STEPS = 100_000
"""Most comprehension (all/exists/map/filter ...) iterations one evaluation may take, nested
ones included; bounds ``l.all(a, l.all(b, l.all(c, ...)))`` over long lists."""
