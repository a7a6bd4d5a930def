"""Build hook: generate the protobuf modules when the package is built."""

import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class GenerateThenBuild(build_py):
    def run(self) -> None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from generate import generate

        generate()
        super().run()


setup(cmdclass={"build_py": GenerateThenBuild})
