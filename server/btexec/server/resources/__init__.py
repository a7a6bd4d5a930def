"""Equipment: the cell's resources, the reservations the executive makes of them, and how a
Task binds a skill's resource slots to them (docs/resources.md)."""
