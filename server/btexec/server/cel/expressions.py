"""The Expression protocol and its implementations: celpy's, a constant, a bare key."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator, Mapping
from typing import Any, Protocol

from btexec.server.cel.cost import Meter
from btexec.server.cel.errors import (
    CelCostError,
    CelError,
    CelEvaluationError,
    UnknownKeyError,
    detach,
)
from btexec.server.cel.evaluator import _Runner
from btexec.server.cel.functions import _BOOLS, _FALSE, _TRUE
from btexec.server.cel.limits import EVALUATION_DEADLINE, INLINE_COST
from btexec.server.cel.slicing import sliced
from btexec.server.cel_values import (
    ConversionError,
    cel_type_name,
)
from celpy.evaluation import CELEvalError


class Expression(Protocol):
    """A compiled expression; evaluate it any number of times.

    ``evaluate`` runs on the calling thread and may spend at most the inline cost
    (``limits.INLINE_COST``, a few ms: what the event loop can afford). ``evaluate_async``
    starts the same way and, past the inline cost, starts again in slices on the loop's thread
    (``slicing.py``) up to the max cost, so the loop keeps answering between slices. Going over
    a limit raises :class:`CelCostError` (a :class:`CelEvaluationError`) naming it.
    """

    text: str
    cost_estimate: float
    """The compile-time worst case (``estimate.py``), in cost units."""

    def evaluate(self, variables: Mapping[str, Any], *, max_cost: int | None = None) -> Any:
        """The celpy value of the expression; raises :class:`CelEvaluationError`.

        ``max_cost`` (default: the inline cost) is for callers off the event loop."""
        ...

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        """The expression as a condition; raises :class:`CelEvaluationError` if not a bool."""
        ...

    async def evaluate_async(self, variables: Mapping[str, Any]) -> Any:
        """``evaluate`` with the whole cost limit, its costly part off the event loop."""
        ...

    async def evaluate_bool_async(self, variables: Mapping[str, Any]) -> bool:
        """``evaluate_bool`` with the whole cost limit, its costly part off the event loop."""
        ...


def _quote(text: str) -> str:
    text = " ".join(text.split())
    return repr(text if len(text) <= 60 else text[:57] + "...")


_UNDECLARED = re.compile(r"undeclared reference to '([^']*)'")


def _missing_key(error: CELEvalError) -> str | None:
    """The key named by an "unknown blackboard key" error, else None."""
    args = error.args
    if len(args) > 2 and args[1] is KeyError and isinstance(args[2], tuple) and args[2]:
        message = args[0] if isinstance(args[0], str) else ""
        if message.startswith("unknown blackboard key"):
            return str(args[2][0])
    return None


def _error_message(error: CELEvalError) -> str:
    message = error.args[0] if error.args and isinstance(error.args[0], str) else "error"
    undeclared = _UNDECLARED.match(message)
    if undeclared:
        return f"unknown name {undeclared.group(1)!r}"
    if message == "no such overload" and len(error.args) > 2 and error.args[2]:
        detail = error.args[2][0] if isinstance(error.args[2], tuple) else error.args[2]
        message = f"no such overload: {str(detail)[:120]}"
    return message if len(message) <= 300 else message[:297] + "..."


class _Snapshot(Mapping[str, Any]):
    """The blackboard values an expression names, read once for a sliced evaluation.

    Between its slices the loop may write the blackboard; the evaluation sees one state. A value
    that cannot be converted keeps its error, raised where the expression reads it.
    """

    def __init__(self, variables: Mapping[str, Any], names: frozenset[str]) -> None:
        self._values: dict[str, Any] = {}
        self.read = self._values  # what it read (to release)
        self._errors: dict[str, Exception] = {}
        for name in names:
            try:
                self._values[name] = variables[name]
            except KeyError:
                continue
            except ConversionError as error:
                self._errors[name] = error

    def __getitem__(self, name: str) -> Any:
        error = self._errors.get(name)
        if error is not None:
            raise error
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)


class _Compiled:
    """An expression evaluated by celpy's interpreter."""

    __slots__ = ("cost_estimate", "max_cost", "names", "runner", "text")

    def __init__(
        self,
        text: str,
        runner: _Runner,
        cost_estimate: float = 0.0,
        max_cost: int = INLINE_COST,
        names: frozenset[str] = frozenset(),
    ) -> None:
        self.text = text
        self.runner = runner
        self.cost_estimate = cost_estimate
        self.max_cost = max_cost  # the cost limit in force when it was compiled
        self.names = names  # every identifier it reads (blackboard keys among them)

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def _inline_meter(self, max_cost: int | None = None) -> Meter:
        if max_cost is not None:
            return Meter(max_cost, "cel max cost")
        if self.max_cost <= INLINE_COST:
            return Meter(self.max_cost, "cel max cost")
        return Meter(INLINE_COST, "cel inline cost")

    def evaluate(self, variables: Mapping[str, Any], *, max_cost: int | None = None) -> Any:
        return self._run(variables, self._inline_meter(max_cost))

    async def evaluate_async(self, variables: Mapping[str, Any]) -> Any:
        inline = self._inline_meter()
        try:
            return self._run(variables, inline)
        except CelCostError as error:
            if error.meter is not inline or inline.limit >= self.max_cost:
                raise
        # Past the loop's share: start again in slices, with the whole limit, over the values
        # as they are now (the blackboard may change between slices). A blackboard's values
        # are converted to CEL in the slices too (a big one cannot be inline: blackboard.py).
        frozen = getattr(variables, "frozen", None)
        source: Mapping[str, Any] = (
            dict(variables)
            if type(variables) is dict
            else frozen(self.names)
            if frozen is not None
            else variables
        )
        deadline = time.monotonic() + EVALUATION_DEADLINE
        meter = Meter(self.max_cost, "cel max cost", deadline=deadline, paced=True)
        return await sliced(self._run_sliced, source, meter)

    def _run_sliced(self, source: Mapping[str, Any], meter: Meter) -> Any:
        """In a slice: read the values, evaluate, then free in slices the big CEL forms the
        blackboard does not keep (``Frozen.release``)."""
        if type(source) is dict:
            return self._run(source, meter)
        snapshot = _Snapshot(source, self.names)
        release = getattr(source, "release", None)
        try:
            result = self._run(snapshot, meter)
        except CelError:  # not GreenletExit: an abandoned work cannot pause
            if release is not None:
                release(snapshot.read)
            raise
        if release is not None:
            release(snapshot.read)
        return result

    def _run(self, variables: Mapping[str, Any], meter: Meter) -> Any:
        try:
            return self._evaluate(variables, meter)
        except CelError as error:  # its frames would keep the evaluation's values (errors.py)
            detach(error)
            raise

    def _evaluate(self, variables: Mapping[str, Any], meter: Meter) -> Any:
        try:
            return self.runner.evaluate(variables, meter)
        except CELEvalError as ex:
            missing = _missing_key(ex)
            if missing is not None:
                raise UnknownKeyError(missing, self.text) from None
            raise CelEvaluationError(_error_message(ex), self.text) from None
        except RecursionError:
            raise CelEvaluationError("expression nests too deeply to evaluate", self.text) from None
        except CelError:
            raise
        except ConversionError as ex:  # a blackboard value that cannot be read (an Any ...)
            raise CelEvaluationError(str(ex), self.text) from None
        except Exception as ex:  # a celpy bug (e.g. a Python error inside a macro)
            detail = f"{type(ex).__name__}: {ex}"
            raise CelEvaluationError(f"evaluation failed: {detail[:200]}", self.text) from None

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        return self._as_bool(self.evaluate(variables))

    async def evaluate_bool_async(self, variables: Mapping[str, Any]) -> bool:
        return self._as_bool(await self.evaluate_async(variables))

    def _as_bool(self, value: Any) -> bool:
        if isinstance(value, _BOOLS):
            return bool(value)
        raise CelEvaluationError(
            f"expression {_quote(self.text)} is {cel_type_name(value)}, not bool", self.text
        )


class _Constant:
    """``true`` or ``false``: no engine needed."""

    __slots__ = ("text", "value")
    cost_estimate = 1.0

    def __init__(self, text: str, value: bool) -> None:
        self.text = text
        self.value = value

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any], *, max_cost: int | None = None) -> Any:
        return _TRUE if self.value else _FALSE

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        return self.value

    async def evaluate_async(self, variables: Mapping[str, Any]) -> Any:
        return _TRUE if self.value else _FALSE

    async def evaluate_bool_async(self, variables: Mapping[str, Any]) -> bool:
        return self.value


class _Key:
    """A bare blackboard key: read directly; celpy only when the key is missing."""

    __slots__ = ("compiled", "name", "text")
    cost_estimate = 1.0

    def __init__(self, text: str, name: str, compiled: _Compiled) -> None:
        self.text = text
        self.name = name
        self.compiled = compiled

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any], *, max_cost: int | None = None) -> Any:
        try:
            return variables[self.name]
        except KeyError:
            return self.compiled.evaluate(variables)  # a type name, or the proper error

    async def evaluate_async(self, variables: Mapping[str, Any]) -> Any:
        try:
            return self.evaluate(variables)  # one read: costly only for a big value
        except CelCostError:  # its conversion is only done in slices (blackboard.py)
            return await self.compiled.evaluate_async(variables)

    async def evaluate_bool_async(self, variables: Mapping[str, Any]) -> bool:
        try:
            return self.evaluate_bool(variables)
        except CelCostError:
            return await self.compiled.evaluate_bool_async(variables)

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        try:
            value = variables[self.name]
        except KeyError:
            return self.compiled.evaluate_bool(variables)
        if isinstance(value, _BOOLS):
            return bool(value)
        raise CelEvaluationError(
            f"expression {_quote(self.text)} is {cel_type_name(value)}, not bool", self.text
        )
