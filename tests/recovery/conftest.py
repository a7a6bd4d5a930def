"""The interpreter harness of tests/server, shared by the recovery tests."""

from tests.server.conftest import Harness, harness

__all__ = ["Harness", "harness"]
