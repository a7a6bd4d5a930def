"""Write and serve btexec skills.

from btexec.skills import SkillContext, SkillError, main, skill

@skill(parameters=EchoParams, returns=EchoResult)
async def echo(params: EchoParams, context: SkillContext) -> EchoResult: ...

if __name__ == "__main__":
    main([echo])   # --listen HOST:PORT
"""

from btexec.skills.cli import main
from btexec.skills.context import SkillContext
from btexec.skills.definition import ErrorCode, Resource, SkillDefinition, skill
from btexec.skills.descriptors import describe, file_descriptor_set
from btexec.skills.errors import SkillError
from btexec.skills.server import SkillServer, serve
from btexec.skills.service import SkillServicer

__all__ = [
    "ErrorCode",
    "Resource",
    "SkillContext",
    "SkillDefinition",
    "SkillError",
    "SkillServer",
    "SkillServicer",
    "describe",
    "file_descriptor_set",
    "main",
    "serve",
    "skill",
]
