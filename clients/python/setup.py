"""Build hooks: generate the firl.v1 gRPC stubs from the repository's proto/ with grpcio-tools.

The stubs are never committed. `pip install ./clients/python` builds in place, so the protos
are found at ../../proto; an sdist carries a copy in proto/ (see SdistWithProtos).
"""

import os
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
PROTO_FILES = ["firl/v1/firl.proto"]


def proto_root() -> Path:
    for root in (HERE / "proto", HERE.parent.parent / "proto"):
        if all((root / f).is_file() for f in PROTO_FILES):
            return root
    raise RuntimeError(
        f"cannot find {PROTO_FILES[0]} in {HERE / 'proto'} or {HERE.parent.parent / 'proto'}: "
        "build the package from a checkout of the firl repository (pip install ./clients/python)"
    )


def generate_stubs(out_dir: Path) -> None:
    from importlib import resources

    from grpc_tools import protoc

    root = proto_root()
    bundled = resources.files("grpc_tools") / "_proto"  # google/protobuf/timestamp.proto
    out_dir.mkdir(parents=True, exist_ok=True)
    args = [
        "grpc_tools.protoc",
        f"-I{root}",
        f"-I{bundled}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        *PROTO_FILES,
    ]
    if protoc.main(args) != 0:
        raise RuntimeError(f"grpc_tools.protoc failed on {root}: {' '.join(args)}")
    # The generated modules import each other as `firl.v1.*`: make that a package.
    (out_dir / "firl" / "v1" / "__init__.py").write_text(
        '"""firl.v1 messages and stubs, generated from proto/firl/v1/firl.proto at build time."""\n'
    )


class BuildPyWithStubs(build_py):
    def run(self):
        super().run()
        # An editable install imports from the source tree, so the stubs go there.
        target = HERE / "src" if getattr(self, "editable_mode", False) else Path(self.build_lib)
        generate_stubs(target)

    def get_outputs(self, include_bytecode=True):
        outputs = super().get_outputs(include_bytecode)
        v1 = os.path.join(self.build_lib, "firl", "v1")
        names = ["__init__.py", "firl_pb2.py", "firl_pb2.pyi", "firl_pb2_grpc.py"]
        return outputs + [os.path.join(v1, n) for n in names]


class SdistWithProtos(sdist):
    def make_release_tree(self, base_dir, files):
        super().make_release_tree(base_dir, files)
        for f in PROTO_FILES:
            dest = Path(base_dir) / "proto" / f
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(proto_root() / f, dest)


setup(cmdclass={"build_py": BuildPyWithStubs, "sdist": SdistWithProtos})
