"""The Expression protocol and its implementations: celpy's, a constant, a bare key."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, Protocol

from btexec.server.cel.errors import CelError, CelEvaluationError, UnknownKeyError
from btexec.server.cel.evaluator import _Runner
from btexec.server.cel.functions import _BOOLS, _FALSE, _TRUE
from btexec.server.cel_values import (
    ConversionError,
    cel_type_name,
)
from celpy.evaluation import CELEvalError


class Expression(Protocol):
    """A compiled expression; evaluate it any number of times."""

    text: str

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        """The celpy value of the expression; raises :class:`CelEvaluationError`."""
        ...

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        """The expression as a condition; raises :class:`CelEvaluationError` if not a bool."""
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


class _Compiled:
    """An expression evaluated by celpy's interpreter."""

    __slots__ = ("runner", "text")

    def __init__(self, text: str, runner: _Runner) -> None:
        self.text = text
        self.runner = runner

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        try:
            return self.runner.evaluate(variables)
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
        value = self.evaluate(variables)
        if isinstance(value, _BOOLS):
            return bool(value)
        raise CelEvaluationError(
            f"expression {_quote(self.text)} is {cel_type_name(value)}, not bool", self.text
        )


class _Constant:
    """``true`` or ``false``: no engine needed."""

    __slots__ = ("text", "value")

    def __init__(self, text: str, value: bool) -> None:
        self.text = text
        self.value = value

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        return _TRUE if self.value else _FALSE

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        return self.value


class _Key:
    """A bare blackboard key: read directly; celpy only when the key is missing."""

    __slots__ = ("compiled", "name", "text")

    def __init__(self, text: str, name: str, compiled: _Compiled) -> None:
        self.text = text
        self.name = name
        self.compiled = compiled

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        try:
            return variables[self.name]
        except KeyError:
            return self.compiled.evaluate(variables)  # a type name, or the proper error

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
