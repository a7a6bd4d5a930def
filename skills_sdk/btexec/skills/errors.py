"""The error a skill raises on purpose."""

from __future__ import annotations


class SkillError(Exception):
    """A skill's own failure: a code of the skill's choosing and a message for a person.

    The server returns it as status ABORTED with a btexec.v1.SkillError in the status
    details; the executive puts "skill 'x' failed (code N): message" on the node.
    """

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.message = message
        self.code = code

    def __repr__(self) -> str:
        return f"SkillError({self.message!r}, code={self.code})"
