"""The world's one error type: a kind that maps onto a gRPC status code, and a message."""

from __future__ import annotations

import enum


class ErrorKind(enum.Enum):
    """Why a world call failed; the servicer maps each onto the gRPC code of the same name."""

    INVALID_ARGUMENT = "INVALID_ARGUMENT"
    NOT_FOUND = "NOT_FOUND"
    OUT_OF_RANGE = "OUT_OF_RANGE"
    FAILED_PRECONDITION = "FAILED_PRECONDITION"
    ABORTED = "ABORTED"
    CANCELLED = "CANCELLED"
    UNAVAILABLE = "UNAVAILABLE"


class WorldError(Exception):
    """A failure a person can act on: the message names what is wrong and where."""

    def __init__(self, kind: ErrorKind, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message

    def __repr__(self) -> str:
        return f"WorldError({self.kind.value}, {self.message!r})"
