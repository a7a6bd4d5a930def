"""Generate the btexec.v1 Python modules and stubs from the .proto files.

Run by `make protos` and by the package build (protos/setup.py). The output
sits beside the .proto files (btexec/v1/*_pb2.py) and is never committed.

google/longrunning/operations.proto is not shipped under that name:
googleapis-common-protos has it as operations_proto.proto while registering
it as operations.proto, so a copy under the registered name goes into
build/proto-deps for protoc and buf; the generated import then resolves to
the wheel's google.longrunning.operations_pb2.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEPS = HERE.parent / "build" / "proto-deps"


def copy_google_protos() -> Path:
    """Copy the googleapis .proto files protoc and buf need into DEPS."""
    import google.api
    import google.longrunning

    site = Path(google.longrunning.__path__[0]).parent
    for sub in ("api", "rpc", "longrunning"):
        for src in (site / sub).glob("*.proto"):
            name = "operations.proto" if src.name == "operations_proto.proto" else src.name
            dst = DEPS / "google" / sub / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            if not dst.exists() or dst.read_bytes() != src.read_bytes():
                shutil.copyfile(src, dst)
    del google.api
    return DEPS


def generate() -> None:
    from grpc_tools import protoc

    deps = copy_google_protos()
    wkt = Path(protoc.__file__).parent / "_proto"
    sources = sorted(str(p.relative_to(HERE)) for p in (HERE / "btexec").rglob("*.proto"))
    args = [
        "protoc",
        f"-I{HERE}",
        f"-I{deps}",
        f"-I{wkt}",
        f"--python_out={HERE}",
        f"--grpc_python_out={HERE}",
    ]
    plugins = _mypy_protobuf_plugins()
    if plugins:
        args += [*plugins, f"--mypy_out={HERE}", f"--mypy_grpc_out={HERE}"]
    else:
        args += [f"--pyi_out={HERE}"]
    rc = protoc.main(args + sources)
    if rc != 0:
        sys.exit(f"protoc failed ({rc}) on {' '.join(sources)}")


def _mypy_protobuf_plugins() -> list[str]:
    """mypy-protobuf's plugins (typed stubs incl. grpc.aio), if installed."""
    found = []
    for name in ("protoc-gen-mypy", "protoc-gen-mypy_grpc"):
        path = Path(sys.executable).parent / name
        exe = str(path) if path.exists() else shutil.which(name)
        if exe is None:
            return []
        found.append(f"--plugin={name}={exe}")
    return found


if __name__ == "__main__":
    generate()
