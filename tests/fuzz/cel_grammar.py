"""A small CEL grammar over the fuzzed trees' blackboard keys.

The trees write a handful of keys (see `KEYS`); expressions read them, so an expression may
meet a key that is missing or holds another type than it expects: those are run-time errors
the tree must report as EXPRESSION_ERROR, never crash on. `ill_typed` makes expressions that
are wrong on purpose (type errors, division by zero, overflow, unknown fields); `broken`
makes texts that must not compile at all.
"""

from __future__ import annotations

import random
from collections.abc import Callable

INT_KEYS = ("i", "j")
"""Keys Data nodes write ints to (and sometimes something else)."""
BOOL_KEYS = ("b",)
STRING_KEYS = ("s",)
LIST_KEYS = ("l",)
COUNTER_KEYS = ("n", "m", "k")
"""Loop/Retry counter keys (ints while their node runs, absent otherwise)."""
ECHO_KEY = "e"
"""Receives the echo skill's EchoResult (text, number, flag, values)."""
POSE_KEY = "p"
"""Receives estimate_pose's EstimatePoseResult (object, pose.x/y/z, score)."""
DIO_KEY = "d"
"""Receives dio_read_input's ListValue of bools."""
KEYS = (
    *INT_KEYS,
    *BOOL_KEYS,
    *STRING_KEYS,
    *LIST_KEYS,
    *COUNTER_KEYS,
    ECHO_KEY,
    POSE_KEY,
    DIO_KEY,
)

WORDS = ("", "a", "ab", "pick", "héllo", "x y", "\\n", "'q'")


class CelGrammar:
    """Random CEL texts of bounded depth; every choice comes from one `random.Random`."""

    def __init__(self, rng: random.Random, max_depth: int = 3) -> None:
        self.rng = rng
        self.max_depth = max_depth

    def _pick(
        self, depth: int, leaves: list[Callable[[], str]], inner: list[Callable[[], str]]
    ) -> str:
        if depth >= self.max_depth or self.rng.random() < 0.35:
            return self.rng.choice(leaves)()
        return self.rng.choice(inner + leaves)()

    def _rare(self, rare: Callable[[], str], usual: Callable[[], str]) -> str:
        """Keys that only some trees write (counters, skill results) are read less often:
        a condition over a missing key ends most runs at once (unknown key)."""
        return rare() if self.rng.random() < 0.25 else usual()

    # -- typed expressions ------------------------------------------------------

    def integer(self, depth: int = 0) -> str:
        r = self.rng
        d = depth + 1
        return self._pick(
            depth,
            [
                lambda: str(r.randint(-3, 20)),
                lambda: self._rare(lambda: r.choice(COUNTER_KEYS), lambda: r.choice(INT_KEYS)),
                lambda: f"{r.choice(LIST_KEYS)}.size()",
                lambda: f"size({r.choice(STRING_KEYS)})",
            ],
            [
                lambda: f"({self.integer(d)} {r.choice('+-*')} {self.integer(d)})",
                lambda: f"({self.integer(d)} {r.choice('/%')} {self.integer(d)})",
                lambda: f"({self.boolean(d)} ? {self.integer(d)} : {self.integer(d)})",
                lambda: f"int({self.string(d)}.size())",
                lambda: f"[{self.integer(d)}, {self.integer(d)}][{r.randint(0, 1)}]",
                lambda: self._rare(lambda: f"int({ECHO_KEY}.number)", lambda: r.choice(INT_KEYS)),
                lambda: f"{self.list_(d)}.size()",
            ],
        )

    def boolean(self, depth: int = 0) -> str:
        r = self.rng
        d = depth + 1
        cmp = ("==", "!=", "<", "<=", ">", ">=")
        return self._pick(
            depth,
            [
                lambda: r.choice(("true", "false")),
                lambda: r.choice(BOOL_KEYS),
                lambda: f"{self.integer(self.max_depth)} {r.choice(cmp)} {r.randint(0, 4)}",
                lambda: self._rare(
                    lambda: r.choice(
                        (
                            f"{POSE_KEY}.score > {r.choice(('0.5', '0.75', '0.9'))}",
                            f"{ECHO_KEY}.flag",
                            f"has({ECHO_KEY}.text)",
                            f"{DIO_KEY}[{r.randint(0, 4)}]",
                        )
                    ),
                    lambda: r.choice(BOOL_KEYS),
                ),
            ],
            [
                lambda: f"{self.integer(d)} {r.choice(cmp)} {self.integer(d)}",
                lambda: f"!{self.boolean(d)}",
                lambda: f"({self.boolean(d)} {r.choice(('&&', '||'))} {self.boolean(d)})",
                lambda: (
                    f"{self.string(d)}.{r.choice(('startsWith', 'endsWith', 'contains'))}"
                    f"({self.string(d)})"
                ),
                lambda: f"{self.integer(d)} in {self.list_(d)}",
                lambda: (
                    f"{self.list_(d)}.{r.choice(('exists', 'all', 'exists_one'))}"
                    f"(x, x {r.choice(cmp)} {self.integer(d)})"
                ),
                lambda: f"{self.string(d)} {r.choice(cmp)} {self.string(d)}",
                lambda: f"({self.boolean(d)} ? {self.boolean(d)} : {self.boolean(d)})",
                lambda: f"{self.list_(d)}.filter(y, y > {r.randint(0, 3)}).size() > 0",
            ],
        )

    def string(self, depth: int = 0) -> str:
        r = self.rng
        d = depth + 1
        return self._pick(
            depth,
            [
                lambda: repr_cel(r.choice(WORDS)),
                lambda: r.choice(STRING_KEYS),
                lambda: self._rare(lambda: f"{ECHO_KEY}.text", lambda: r.choice(STRING_KEYS)),
            ],
            [
                lambda: f"({self.string(d)} + {self.string(d)})",
                lambda: f"string({self.integer(d)})",
                lambda: f"({self.boolean(d)} ? {self.string(d)} : {self.string(d)})",
            ],
        )

    def list_(self, depth: int = 0) -> str:
        r = self.rng
        d = depth + 1
        return self._pick(
            depth,
            [
                lambda: "[" + ", ".join(str(r.randint(0, 9)) for _ in range(r.randint(0, 4))) + "]",
                lambda: r.choice(LIST_KEYS),
                lambda: self._rare(lambda: f"{ECHO_KEY}.values", lambda: r.choice(LIST_KEYS)),
            ],
            [
                lambda: f"({self.list_(d)} + {self.list_(d)})",
                lambda: f"{self.list_(d)}.map(z, z * 2)",
                lambda: f"{self.list_(d)}.filter(w, w % 2 == 0)",
                lambda: f"[{self.integer(d)}, {self.integer(d)}]",
            ],
        )

    def costly(self) -> str:
        """A bool over a few thousand cost units: more than an evaluation may spend on the
        event loop at once, far below the limit, so it must run (in slices), not fail."""
        size = self.rng.randint(60, 150)
        items = ", ".join(str(i) for i in range(size))
        return f"[{items}].map(x, [x, x, x, x, x, x]).map(y, y.size()).size() > {size // 2}"

    def too_costly(self) -> str:
        """Far over the cost limit (issue 8's freeze): refused when compiled, never run."""
        items = ", ".join(str(i) for i in range(self.rng.randint(60, 100)))
        big = f"[{items}]"
        return self.rng.choice(
            (
                f"i == 1 && {big}.map(x, {big}.map(y, {big} + {big})).size() > 0",
                f"{big}.all(a, {big}.all(b, {big}.all(c, a + b + c >= 0)))",
            )
        )

    def value(self) -> str:
        """Any typed expression (what a Data node stores)."""
        kind = self.rng.choice((self.integer, self.boolean, self.string, self.list_))
        return kind()

    # -- wrong on purpose ---------------------------------------------------------

    def ill_typed(self) -> str:
        """Compiles, but fails (or may fail) when evaluated."""
        r = self.rng
        return r.choice(
            (
                lambda: f"{self.string()} + {self.integer()} == 1",
                lambda: f"{self.integer()} && true",
                lambda: f"{self.list_()} > 3",
                lambda: f"1 / {r.choice(('0', '(i - i)', '(n * 0)'))} == 1",
                lambda: f"{self.list_()}[{r.randint(5, 100)}] == 1",
                lambda: "nosuchkey == 1",
                lambda: f"{ECHO_KEY}.nosuchfield == 1",
                lambda: f"int({repr_cel('abc')}) == 1",
                lambda: f"9223372036854775807 + {self.integer()} > 0",
                lambda: f"-9223372036854775807 - 2 < {self.integer()}",
                lambda: f"{self.string()} < {self.integer()}",
                lambda: f"{self.list_()}.all(x, x)",
                lambda: f"size({self.boolean()}) == 1",
                lambda: f"{self.integer()}",  # an int where a bool is needed
                lambda: f"{r.choice(INT_KEYS)}",  # a bare key: int, not bool
                lambda: f"{DIO_KEY}.exists(q, q + 1 > 0)",
            )
        )()

    def broken(self) -> str:
        """Does not compile: syntax errors, unknown functions, bad macros, empty text."""
        r = self.rng
        return r.choice(
            (
                lambda: "",
                lambda: "   ",
                lambda: f"{self.boolean()} &&",
                lambda: f"({self.boolean()}",
                lambda: "1 +* 2 == 3",
                lambda: "nosuchfunction(1) == 1",
                lambda: f"{self.list_()}.exists(1, true)",
                lambda: "'unterminated == 1",
                lambda: "a.b.c(",
                lambda: "1 == 2 == ",
                lambda: "[1, 2",
                lambda: "{1: }",
            )
        )()


def repr_cel(text: str) -> str:
    """A CEL string literal (double quotes; backslashes and quotes escaped)."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
