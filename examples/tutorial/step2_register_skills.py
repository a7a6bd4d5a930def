"""Step 2: a skill server. Start the robot skills and register them with the executive."""

from __future__ import annotations

import inspect

from btexec.client import connect
from cell import empty_cell, skill_server

with empty_cell() as address, skill_server("robot.py") as robot:
    solution = connect(address)
    skills = solution.register_skill_server(robot)
    print(f"skills: {', '.join(skills.ids())}")
    print(f"move_joints{inspect.signature(skills.move_joints)}")
    print(skills.move_joints.__doc__.splitlines()[0])
