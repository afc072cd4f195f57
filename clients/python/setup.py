"""Build hooks: generate the firl.v1 gRPC stubs from the repository's proto/ with grpcio-tools.

The stubs are never committed. `pip install ./clients/python` builds in place, so the protos
are found at ../../proto; an sdist carries a copy in proto/ (see SdistWithProtos).

protoc types the messages (firl_pb2.pyi, --pyi_out) but not the service stubs, so this also
writes firl_pb2_grpc.pyi from the services in the compiled descriptor: the package is typed
(py.typed) through to `Client.skills.PutSkill` and friends.
"""

from __future__ import annotations

import os
import shutil
import tempfile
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
    with tempfile.TemporaryDirectory() as scratch:
        descriptors = Path(scratch) / "firl.binpb"
        args = [
            "grpc_tools.protoc",
            f"-I{root}",
            f"-I{bundled}",
            f"--python_out={out_dir}",
            f"--pyi_out={out_dir}",
            f"--grpc_python_out={out_dir}",
            f"--descriptor_set_out={descriptors}",
            *PROTO_FILES,
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"grpc_tools.protoc failed on {root}: {' '.join(args)}")
        services = descriptors.read_bytes()
    v1 = out_dir / "firl" / "v1"
    # The generated modules import each other as `firl.v1.*`: make that a package.
    (v1 / "__init__.py").write_text(
        '"""firl.v1 messages and stubs, generated from proto/firl/v1/firl.proto at build time."""\n'
    )
    (v1 / "firl_pb2_grpc.pyi").write_text(grpc_stub_types(services))


# How each streaming kind of method is called on a stub and implemented by a servicer.
_CALLABLES = {
    (False, False): "UnaryUnaryMultiCallable",
    (False, True): "UnaryStreamMultiCallable",
    (True, False): "StreamUnaryMultiCallable",
    (True, True): "StreamStreamMultiCallable",
}


def grpc_stub_types(descriptor_set: bytes) -> str:
    """firl_pb2_grpc.pyi: the types of the stubs, servicers and add_*_to_server functions
    grpc_tools generates for the services of the firl.v1 package (the types of grpc's
    MultiCallables come from types-grpcio, as any client of grpc's stubs reads them)."""
    from google.protobuf import descriptor_pb2

    files = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file
    (proto,) = [f for f in files if f.name == PROTO_FILES[0]]
    prefix = f".{proto.package}."

    def message(type_name: str) -> str:
        if not type_name.startswith(prefix):
            raise RuntimeError(f"{type_name}: a service method type outside {proto.package}")
        return "firl_pb2." + type_name[len(prefix) :]

    lines = [
        '"""Types of firl_pb2_grpc, written by setup.py from proto/firl/v1/firl.proto."""',
        "",
        "from collections.abc import Iterator",
        "from typing import Any",
        "",
        "import grpc",
        "",
        "from firl.v1 import firl_pb2",
    ]
    for service in proto.service:
        lines += ["", f"class {service.name}Stub:"]
        lines.append("    def __init__(self, channel: grpc.Channel) -> None: ...")
        for m in service.method:
            request, response = message(m.input_type), message(m.output_type)
            kind = _CALLABLES[(m.client_streaming, m.server_streaming)]
            lines.append(f"    {m.name}: grpc.{kind}[{request}, {response}]")
        lines += ["", f"class {service.name}Servicer:"]
        for m in service.method:
            request, response = message(m.input_type), message(m.output_type)
            if m.client_streaming:
                request_arg = f"request_iterator: Iterator[{request}]"
            else:
                request_arg = f"request: {request}"
            returns = f"Iterator[{response}]" if m.server_streaming else response
            lines.append(
                f"    def {m.name}(self, {request_arg}, context: grpc.ServicerContext) -> "
                f"{returns}: ..."
            )
        lines += [
            "",
            f"def add_{service.name}Servicer_to_server("
            f"servicer: {service.name}Servicer, server: grpc.Server) -> None: ...",
        ]
    # grpc_tools' experimental per-service classes (static methods over a target) stay untyped.
    lines += ["", "def __getattr__(name: str) -> Any: ..."]
    return "\n".join(lines) + "\n"


class BuildPyWithStubs(build_py):
    def run(self) -> None:
        super().run()
        # An editable install imports from the source tree, so the stubs go there.
        target = HERE / "src" if getattr(self, "editable_mode", False) else Path(self.build_lib)
        generate_stubs(target)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        v1 = os.path.join(self.build_lib, "firl", "v1")
        names = [
            "__init__.py",
            "firl_pb2.py",
            "firl_pb2.pyi",
            "firl_pb2_grpc.py",
            "firl_pb2_grpc.pyi",
        ]
        return outputs + [os.path.join(v1, n) for n in names]


class SdistWithProtos(sdist):
    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        for f in PROTO_FILES:
            dest = Path(base_dir) / "proto" / f
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(proto_root() / f, dest)


setup(cmdclass={"build_py": BuildPyWithStubs, "sdist": SdistWithProtos})
