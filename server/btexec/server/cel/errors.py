"""The errors btexec's CEL raises: short, human, never embedding the blackboard."""

from __future__ import annotations

from typing import Any


class CelError(Exception):
    """A CEL problem; ``message`` is short and human and never embeds the blackboard."""

    def __init__(self, message: str, expression: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.expression = expression

    def __str__(self) -> str:
        return self.message


class CelCompileError(CelError):
    """The text is not a valid expression (syntax, length, unknown function ...)."""


class CelEvaluationError(CelError):
    """Evaluating failed: unknown key, no such field, wrong types, not a bool ..."""


class UnknownKeyError(CelEvaluationError):
    """The expression reads a blackboard key that is not there (`key` names it)."""

    def __init__(self, key: str, expression: str | None = None) -> None:
        super().__init__(f"unknown blackboard key {key!r}", expression)
        self.key = key


class CelCostError(CelEvaluationError):
    """An evaluation went over a cost limit or its deadline; ``limit`` names which one.

    ``meter`` is the meter that ran out (the evaluator uses it to tell its inline part,
    which may continue off the loop, from the whole budget).
    """

    def __init__(self, message: str, limit: str, meter: Any = None) -> None:
        super().__init__(message)
        self.limit = limit
        self.meter = meter


class CelCostEstimateError(CelCompileError):
    """The compile-time estimate of an expression's worst case is over the cost limit."""

    def __init__(self, message: str, estimate: float, limit: int) -> None:
        super().__init__(message)
        self.estimate = estimate
        self.limit = limit


def detach(error: BaseException) -> None:
    """Drops the frames ``error`` came through; re-raise it (``raise``) where it leaves the engine.

    A traceback keeps every frame it passed alive, and with them their locals: a refused
    compile's whole parse tree (13,000 lark Trees for 2 KB), a failed evaluation's partial
    results. A gRPC handler that aborts with it puts it in a reference cycle (grpc.aio's
    AbortError, its traceback, the handler's frames), so all of that waited for the cyclic
    collector, whose single collection of ~50,000 objects held the loop 70-280 ms (measured
    here: the gen1 collection just after a sliced evaluation). Without the frames, a refused
    expression is freed by reference counting when its request ends. The message is the
    product (CelError never needs its frames); the chain of contexts loses its frames too.
    """
    link: BaseException | None = error
    while link is not None:
        link.__traceback__ = None
        if link.__suppress_context__:
            link.__context__ = None
        link = link.__cause__ or link.__context__
