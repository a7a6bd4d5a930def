"""What can go wrong between the executive and its skill servers."""

from __future__ import annotations

from btexec.server.failures import Reason


class SkillCallError(Exception):
    """A skill call that failed, ready to fail its Task node.

    `reason` is a btexec.v1.FailureReason value, `message` the node's failure message (e.g.
    "skill 'fail' failed (code 7): boom"); `skill_code` is the skill's own code for a skill
    error, else None.
    """

    def __init__(self, reason: Reason, message: str, skill_code: int | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.skill_code = skill_code


class SkillServerUnavailable(Exception):
    """A skill server could not be reached or did not describe its skills."""


class InvalidSkillServerAddress(ValueError):
    """A skill server address that is not HOST:PORT."""


class SkillServerRejected(ValueError):
    """A skill server's description cannot be registered: a skill id another server already
    serves, a message file that conflicts with one already registered, or missing
    descriptors."""


class UnknownMessageType(KeyError):
    """A message type neither a registered skill server nor the executive knows."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown message type"
