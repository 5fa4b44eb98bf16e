"""Build hook: compile the service's protobuf file into ``causalnav._proto`` at build time.

The proto is read from the repository (``../../proto/causalnav.proto``, or the directory named
by ``CAUSALNAV_PROTO_DIR``), so the installed stubs are generated from exactly the file the
server was built from and cannot drift from it.
"""

import os
import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO_FILE = "causalnav.proto"


def proto_dir() -> pathlib.Path:
    named = os.environ.get("CAUSALNAV_PROTO_DIR")
    path = pathlib.Path(named) if named else HERE.parent.parent / "proto"
    if not (path / PROTO_FILE).is_file():
        raise SystemExit(
            f"causalnav: {path / PROTO_FILE} not found; build from a causalnav checkout "
            "or set CAUSALNAV_PROTO_DIR to the directory holding causalnav.proto"
        )
    return path


class BuildWithStubs(build_py):
    """``build_py`` that first writes ``causalnav/_proto/causalnav_pb2{,_grpc}.py``."""

    def run(self):
        from grpc_tools import protoc  # a build requirement (pyproject.toml)
        import grpc_tools

        out = pathlib.Path(self.build_lib)
        (out / "causalnav" / "_proto").mkdir(parents=True, exist_ok=True)
        well_known = pathlib.Path(grpc_tools.__file__).parent / "_proto"
        # Mapping the proto directory to `causalnav/_proto` makes the generated gRPC module
        # import its messages as `causalnav._proto.causalnav_pb2`, inside the package.
        args = [
            "grpc_tools.protoc",
            f"-I{well_known}",
            f"-Icausalnav/_proto={proto_dir()}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            f"--grpc_python_out={out}",
            f"causalnav/_proto/{PROTO_FILE}",
        ]
        if protoc.main(args) != 0:
            raise SystemExit("causalnav: protoc failed on " + str(proto_dir() / PROTO_FILE))
        super().run()


setup(cmdclass={"build_py": BuildWithStubs})
