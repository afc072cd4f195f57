"""The generated firl.v1 messages (`pb`) and service stubs (`rpc`).

They are generated from proto/firl/v1/firl.proto when the package is built (setup.py), so
this import fails in a plain source checkout: install the package (pip install ./clients/python).
"""

try:
    from firl.v1 import firl_pb2 as pb
    from firl.v1 import firl_pb2_grpc as rpc
except ImportError as e:  # pragma: no cover - only without a build
    raise ImportError(
        "firl's gRPC stubs are missing: they are generated at build time, so install the "
        "package (pip install ./clients/python) instead of importing it from the source tree"
    ) from e

__all__ = ["pb", "rpc"]
