"""What a Python user expects of the package: it ships its types (py.typed, every public
signature annotated), job states print as names, every exception it raises is a FirlError,
calls take a timeout, fit-config enums take the names the proto and the firl CLI use, and
the objects it hands back have readable reprs."""

from __future__ import annotations

import ast
import builtins
import enum
import importlib
import inspect
import pickle
import re
import time
from importlib import resources
from pathlib import Path

import grpc
import numpy as np
import pytest

import firl
import firl.minigrid as fm
from box_skills import OBS, observations
from conftest import run_firl

# ---------------------------------------------------------------------------- types


def test_the_package_ships_its_types():
    root = resources.files("firl")
    assert (root / "py.typed").is_file()
    # protoc's message stubs and setup.py's service stubs come with the generated modules.
    assert (root / "v1" / "firl_pb2.pyi").is_file()
    grpc_stubs = (root / "v1" / "firl_pb2_grpc.pyi").read_text()
    assert "class ActingStub:" in grpc_stubs
    assert (
        "ActStream: grpc.StreamStreamMultiCallable[firl_pb2.ActStreamRequest, "
        "firl_pb2.ActResponse]" in grpc_stubs
    )


def package_modules():
    """The package's modules (firl.v1's generated ones aside), imported."""
    root = Path(firl.__file__).parent
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[0] != "v1":
            yield importlib.import_module(".".join(("firl", *parts)).removesuffix(".__init__"))


def public_callables():
    """(qualified name, function) of every public function and method (properties,
    classmethods and __init__ included) the package's modules define."""
    for module in package_modules():
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj
            elif inspect.isclass(obj) and not issubclass(obj, enum.Enum):
                for attr, member in vars(obj).items():
                    if attr.startswith("_") and attr != "__init__":
                        continue
                    if attr == "__init__" and getattr(obj, "_is_protocol", False):
                        continue  # typing.Protocol's own __init__, not the package's code
                    if isinstance(member, property):
                        member = member.fget
                    elif isinstance(member, (classmethod, staticmethod)):
                        member = member.__func__
                    if inspect.isfunction(member):
                        yield f"{module.__name__}.{name}.{attr}", member


def test_every_public_function_and_method_is_fully_annotated():
    missing = []
    checked = 0
    for qualified, fn in public_callables():
        signature = inspect.signature(fn)
        for p in signature.parameters.values():
            if p.name in ("self", "cls"):
                continue
            checked += 1
            if p.annotation is inspect.Parameter.empty:
                missing.append(f"{qualified}({p.name})")
        if signature.return_annotation is inspect.Signature.empty:
            missing.append(f"{qualified} -> ?")
    assert checked > 250
    assert not missing, missing


# ---------------------------------------------------------------------------- job states


def test_job_state_is_an_int_enum_mirroring_the_proto():
    assert issubclass(firl.JobState, enum.IntEnum)
    assert {f"JOB_STATE_{s.name}": int(s) for s in firl.JobState} == dict(firl.pb.JobState.items())
    state = firl.JobState.SUCCEEDED
    assert state == firl.pb.JOB_STATE_SUCCEEDED == 3 and firl.JobState(3) is state
    assert (
        str(state) == "SUCCEEDED" and f"{state}" == "SUCCEEDED" and f"{state:>10}" == " SUCCEEDED"
    )
    assert repr(state) == "<JobState.SUCCEEDED: 3>" and int(state) == 3
    # A state a newer server may send does not break the client.
    future = firl.JobState(42)
    assert future == 42 and str(future) == "UNKNOWN_42"
    with pytest.raises(ValueError):
        firl.JobState("SUCCEEDED")


def test_fit_and_job_helpers_return_jobs_whose_state_prints_as_its_name(client, box_task):
    job = box_task["job"]  # client.fit
    assert isinstance(job, firl.Job) and job.state is firl.JobState.SUCCEEDED
    assert str(job.state) == "SUCCEEDED" and f"state {job.state}" == "state SUCCEEDED"
    # Comparisons with the proto's ints keep working.
    assert job.state == firl.pb.JOB_STATE_SUCCEEDED and job.state == 3
    assert job.done and job.succeeded and job.report is not None and job.report.gate.passed
    assert job.created is not None and job.finished is not None
    assert job.created.tzinfo is not None and job.created <= job.finished
    assert isinstance(job.message, firl.pb.Job) and job.message.id == job.id
    shown = repr(job)
    assert shown.startswith("Job(id=") and "JobState.SUCCEEDED" in shown and "report" not in shown

    for again in (client.get_job(job.id), *client.list_jobs("box-task")):
        assert isinstance(again, firl.Job) and again.state is firl.JobState.SUCCEEDED
    assert client.get_job(job.id) == job
    # A task of its own: refitting box-task would change the versions other tests expect.
    client.create_task("conv-jobs", ["box-left", "box-mlp"], observation="minimal")
    client.upload_demonstration("conv-jobs", box_task["steps"])
    started = client.start_fit("conv-jobs")
    assert isinstance(started, firl.Job) and started.state in (
        firl.JobState.QUEUED,
        firl.JobState.RUNNING,
        firl.JobState.SUCCEEDED,
    )
    final = client.watch(started.id, progress=False)
    assert final.state is firl.JobState.SUCCEEDED and final.done
    assert isinstance(client.cancel_job(started.id), firl.Job)  # finished: returned unchanged


# ---------------------------------------------------------------------------- errors


def exception_classes():
    for module_name in ("firl", "firl.errors", "firl.client", "firl.acting"):
        module = __import__(module_name, fromlist=["_"])
        for obj in vars(module).values():
            if inspect.isclass(obj) and issubclass(obj, BaseException):
                if obj.__module__.startswith("firl"):
                    yield obj


def test_every_exception_class_of_the_package_is_a_firl_error():
    classes = set(exception_classes())
    assert firl.FitFailed in classes and len(classes) >= 6
    for cls in classes:
        assert issubclass(cls, firl.FirlError), cls
    assert issubclass(firl.InvalidArgument, ValueError)
    assert issubclass(firl.InvalidArgumentType, TypeError)
    assert issubclass(firl.FailedPrecondition, RuntimeError)
    assert issubclass(firl.DeadlineExceeded, TimeoutError)


BUILTIN_EXCEPTIONS = {
    name
    for name, obj in vars(builtins).items()
    if inspect.isclass(obj) and issubclass(obj, BaseException)
}


def test_the_package_raises_no_bare_builtin_exception():
    """Every `raise` in the package raises one of its FirlErrors (or re-raises), except the
    ImportError of a source tree without the generated stubs."""
    root = Path(firl.__file__).parent
    found = []
    for path in sorted(root.rglob("*.py")):
        relative = path.relative_to(root)
        if relative.parts[0] == "v1":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Raise) or node.exc is None:
                continue
            call = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(call, ast.Name) and call.id in BUILTIN_EXCEPTIONS:
                if (str(relative), call.id) != ("v1_stubs.py", "ImportError"):
                    found.append(f"{relative}:{node.lineno}: raise {call.id}")
    assert not found, found


def test_fit_failed_is_a_firl_error(client, box_task):
    client.create_task(
        "conv-slow", ["box-left", "box-mlp"], fit={"learning_rate": 1e-9, "max_epochs": 100_000}
    )
    client.upload_demonstration("conv-slow", [([0.1, 0.2, 0.3, 0.4], 0, 1.0, [0.0])])
    job = client.start_fit("conv-slow")
    client.cancel_job(job.id)
    with pytest.raises(firl.FirlError) as e:
        client.watch(job.id, progress=False)
    assert isinstance(e.value, firl.FitFailed) and e.value.code == grpc.StatusCode.CANCELLED
    assert e.value.job.state is firl.JobState.CANCELLED
    assert str(e.value) == f"fit job {job.id} of task 'conv-slow' ended JOB_STATE_CANCELLED"
    copy = pickle.loads(pickle.dumps(e.value))
    assert type(copy) is firl.FitFailed and copy.job == e.value.job and str(copy) == str(e.value)


def test_client_side_errors_are_firl_errors_and_the_builtin_ones(client):
    with pytest.raises(firl.InvalidArgument) as e:
        client.act("box-task", [0.0, float("inf"), 0.0, 0.0], [1.0])
    assert isinstance(e.value, ValueError) and e.value.code_name == "INVALID_ARGUMENT"
    assert str(e.value) == "observation[1]: inf is not a finite number" and e.value.method == ""
    with pytest.raises(firl.InvalidArgumentType) as e:
        client.act("box-task", [0.0] * OBS, [1.0], grid_size=1.5)
    assert isinstance(e.value, TypeError)
    with pytest.raises(firl.InvalidArgument, match="observation: not a flat sequence"):
        client.act("box-task", ["left", "right"], [1.0])
    with pytest.raises(firl.InvalidArgumentType, match=r"steps\[0\]: .*'obs'"):
        client.upload_demonstration("box-task", [{"obs": [0.0] * OBS, "action": 0}])
    with pytest.raises(firl.InvalidArgumentType, match=r"pool\[1\]: expected a skill name"):
        client.create_task("conv-bad-pool", ["box-left", 7])
    with client.session("box-task") as session:
        with pytest.raises(firl.FailedPrecondition) as e:
            session.end_episode(success=True, total_return=1.0, steps=1)
        assert isinstance(e.value, RuntimeError)
    with pytest.raises(firl.FailedPrecondition, match="closed"):
        session.step([0.0] * OBS, [1.0])
    with pytest.raises(firl.InvalidArgument, match="order"):
        fm.OpenDoorsEnv(order=())


def test_server_errors_pick_the_subclass_of_their_code(client):
    with pytest.raises(firl.InvalidArgument) as e:
        client.create_task("bad name!", ["open-red"])
    assert e.value.method == "CreateTask" and isinstance(e.value, ValueError)
    assert str(e.value).startswith("INVALID_ARGUMENT (CreateTask): spec.name")
    assert repr(e.value).startswith("InvalidArgument(INVALID_ARGUMENT, 'spec.name")
    client.create_task("conv-unfitted", ["open-red", "open-blue"])
    with pytest.raises(firl.FailedPrecondition) as e:
        client.act("conv-unfitted", [1] * 147, [0.0, 0.0])
    assert e.value.code_name == "FAILED_PRECONDITION" and e.value.method == "Act"
    with pytest.raises(firl.FirlError) as e:
        client.get_task("conv-no-such-task")
    assert type(e.value) is firl.FirlError and e.value.code_name == "NOT_FOUND"
    copy = pickle.loads(pickle.dumps(e.value))
    assert (copy.code, copy.message, copy.method, str(copy)) == (
        e.value.code,
        e.value.message,
        e.value.method,
        str(e.value),
    )


# ---------------------------------------------------------------------------- timeouts


@pytest.fixture(scope="module")
def big_weights():
    """A 4 MiB network (4-1024-1024-2): its upload takes longer than a tiny timeout (grpc
    starts a call whose deadline has already passed, and a call answered within a
    millisecond, like Ping, can still beat it)."""
    rng = np.random.default_rng(0)
    sizes = [OBS, 1024, 1024, 2]
    tensors = {}
    for k in range(3):
        tensors[f"{2 * k}.weight"] = rng.normal(0, 0.01, (sizes[k + 1], sizes[k]))
        tensors[f"{2 * k}.bias"] = np.zeros(sizes[k + 1])
    return firl.skills.numpy_weights(tensors, activation="tanh")


def put_big(client, name, weights, **kwargs):
    return client.put_skill(
        name, weights, firl.skills.box([OBS]), firl.skills.discrete(2), **kwargs
    )


def test_a_tiny_timeout_raises_deadline_exceeded(client, big_weights):
    with pytest.raises(firl.DeadlineExceeded) as e:
        put_big(client, "conv-big-tiny", big_weights, timeout=1e-6)
    error = e.value
    assert isinstance(error, firl.FirlError) and isinstance(error, TimeoutError)
    assert error.code == grpc.StatusCode.DEADLINE_EXCEEDED and error.method == "PutSkill"
    assert error.timeout == 1e-6
    assert str(error).startswith(
        "DEADLINE_EXCEEDED (PutSkill): the server did not answer within the timeout of 1e-06 s"
    )
    client.ping(timeout=10)  # the channel goes on
    assert "conv-big-tiny" not in {s.name for s in client.list_skills()}  # nothing stored
    assert put_big(client, "conv-big-tiny", big_weights, timeout=60).version == 1


def test_the_clients_default_timeout_applies_unless_a_call_overrides_it(server, big_weights):
    with server.client(token=None, timeout=1e-6) as c:
        assert c.timeout == 1e-6 and repr(c) == f"Client({server.address!r}, timeout=1e-06)"
        with pytest.raises(firl.DeadlineExceeded, match=r"PutSkill.*1e-06 s"):
            put_big(c, "conv-big-default", big_weights)
        # None: no deadline for this call; a number: this call's own.
        assert put_big(c, "conv-big-default", big_weights, timeout=None).version == 1
        assert c.get_skill("conv-big-default", timeout=30).version == 1
        assert isinstance(c.list_tasks(timeout=None), list)
    for bad, error in [(0, firl.InvalidArgument), (-1.0, firl.InvalidArgument), ("1", TypeError)]:
        with pytest.raises(error, match="timeout"):
            firl.Client(server.address, timeout=bad)
        with server.client(token=None) as c, pytest.raises(error, match="timeout"):
            c.ping(timeout=bad)


def test_a_watch_past_its_timeout_raises_and_the_fit_goes_on(client, nets, box_task):
    # A small learning rate on a long demonstration: the fit runs for a minute or more (each
    # epoch a few milliseconds, so a cancel ends it at once).
    client.create_task(
        "conv-watch",
        ["box-left", "box-mlp"],
        observation="minimal",
        fit={"learning_rate": 1e-5, "hidden": [256], "max_epochs": 100_000},
    )
    obs = observations(np.random.default_rng(11), nets["mlp"], want=1, n=16)
    steps = [(o, 0, float(k == 7), [0.0]) for k, o in enumerate(obs[:8])]
    steps += [(o, 1, float(k == 7), [1.0]) for k, o in enumerate(obs[8:])]
    client.upload_demonstration("conv-watch", steps * 20)
    job = client.start_fit("conv-watch")
    try:
        started = time.monotonic()
        with pytest.raises(firl.DeadlineExceeded) as e:
            client.watch(job.id, progress=False, timeout=0.5)
        took = time.monotonic() - started
        assert 0.5 <= took < 20, took
        assert e.value.method == "WatchJob" and e.value.timeout == 0.5
        assert f"fit job {job.id} of task 'conv-watch' did not end within 0.5 s" in str(e.value)
        assert f"cancel_job('{job.id}')" in str(e.value)
        assert not client.get_job(job.id).done  # the fit goes on
        with pytest.raises(firl.DeadlineExceeded, match="did not end within 0.2 s"):
            client.fit("conv-watch", progress=True, timeout=0.2)  # queued behind the first
    finally:
        for j in client.list_jobs("conv-watch"):
            client.cancel_job(j.id)
    assert {j.state for j in client.list_jobs("conv-watch")} == {firl.JobState.CANCELLED}


def test_a_session_timeout_bounds_the_stream(client, box_task, monkeypatch):
    x = np.zeros(OBS, dtype=np.float32)
    with client.session("box-task", timeout=2.0) as session:
        assert session.timeout == 2.0
        session.step(x, [1.0])
        time.sleep(2.5)
        with pytest.raises(firl.DeadlineExceeded, match="session's timeout of 2 s"):
            session.step(x, [1.0])
        assert session.closed
    # Unary sessions pass theirs to each Act and ReportEpisode call (those answer within a
    # millisecond, too fast for a tiny deadline to fire reliably: see big_weights).
    timeouts = []
    act, report = client.act, client.report_episode

    def spy(call):
        def wrapped(*args, **kwargs):
            timeouts.append(kwargs["timeout"])
            return call(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(client, "act", spy(act))
    monkeypatch.setattr(client, "report_episode", spy(report))
    with client.unary_session("box-task", timeout=7.5) as unary:
        unary.step(x, [1.0])
        unary.end_episode(success=False, total_return=0.0, steps=1)
    with client.unary_session("box-task") as unary:
        unary.step(x, [1.0])
    assert timeouts == [7.5, 7.5, firl.DEFAULT_TIMEOUT]


# ---------------------------------------------------------------------------- fit config


def cli_choices(flag: str) -> list[str]:
    """The values `firl task create --help` lists for `flag`."""
    text = run_firl("task", "create", "--help")
    block = text.split(f"{flag} <", 1)[1].split("\n\n      --", 1)[0]
    return re.findall(r"^\s+- ([a-z-]+)", block, flags=re.M)


@pytest.mark.parametrize(
    ("flag", "key", "mapping", "enum_name"),
    [
        ("--loss", "loss", "LOSSES", "Loss"),
        ("--action-match", "action_match", "ACTION_MATCHES", "ActionMatch"),
    ],
)
def test_fit_enums_take_the_clis_and_the_protos_names(
    server, client, box_task, flag, key, mapping, enum_name
):
    names, proto_enum = getattr(firl, mapping), getattr(firl.pb, enum_name)
    choices = cli_choices(flag)
    assert choices and set(names) == set(choices) | set(proto_enum.keys())
    for k, name in enumerate(choices):
        # The CLI and the Python client store the same value for each of its names.
        by_cli, by_python = f"conv-cli-{key}-{k}", f"conv-py-{key}-{k}"
        run_firl(
            "task", "create", by_cli, "--server", server.address, "--pool", "box-left", flag, name
        )
        client.create_task(by_python, ["box-left"], fit={key: name})
        stored = getattr(client.get_task(by_python).spec.fit, key)
        assert stored == getattr(client.get_task(by_cli).spec.fit, key), name
        assert stored == names[name]
    for name, value in proto_enum.items():
        assert firl.fit_config({key: name}) == firl.pb.FitConfig(**{key: value})
        assert firl.fit_config({key: value}) == firl.pb.FitConfig(**{key: value})


def test_plain_loss_is_accepted_and_unknown_names_list_the_accepted_ones(client, box_task):
    task = client.create_task("conv-plain", ["box-left", "box-mlp"], fit={"loss": "plain"})
    assert task.spec.fit.loss == firl.pb.LOSS_PLAIN
    with pytest.raises(ValueError) as e:
        client.create_task("conv-nope", ["box-left"], fit={"loss": "rewards"})
    assert isinstance(e.value, firl.InvalidArgument)
    assert str(e.value) == (
        "fit.loss: 'rewards' is not one of 'plain', 'reward', 'positive-reward', "
        "'return-to-go', 'LOSS_UNSPECIFIED', 'LOSS_PLAIN', 'LOSS_REWARD_AUGMENTED', "
        "'LOSS_POSITIVE_REWARD', 'LOSS_RETURN_TO_GO' (or their enum values)"
    )
    with pytest.raises(ValueError, match="fit.action_match: 'fuzzy' is not one of 'automatic'"):
        firl.fit_config({"action_match": "fuzzy"})
    with pytest.raises(ValueError, match="fit.loss: 99 is not one of"):
        firl.fit_config({"loss": 99})
    with pytest.raises(ValueError, match="fit: FitConfig has no field 'epochs' .*max_epochs"):
        firl.fit_config({"epochs": 10})
    with pytest.raises(TypeError, match="fit.seed: 'one'"):
        firl.fit_config({"seed": "one"})
    with pytest.raises(ValueError, match="rollout.mode: 'sometimes' is not one of 'immediate'"):
        firl.rollout_policy("sometimes")
    assert firl.rollout_policy("ROLLOUT_MODE_SHADOW").mode == firl.pb.ROLLOUT_MODE_SHADOW
    gate = firl.fit_config({"gate": {"min_coverage": 0.25}, "hidden": [16]})
    assert gate.gate.min_coverage == 0.25 and list(gate.hidden) == [16]


# ---------------------------------------------------------------------------- the rest


def test_clients_close_once_and_show_their_server(server):
    c = server.client(token=None)
    assert repr(c) == f"Client({server.address!r})" and not c.closed
    with c:
        c.ping()
    assert c.closed and repr(c).endswith("(closed)")
    c.close()  # idempotent
    with pytest.raises(firl.FirlError):
        c.ping()


def test_what_the_client_hands_back_shows_briefly(client, box_task, nets):
    rng = np.random.default_rng(5)
    (x,) = observations(rng, nets["mlp"], 1, 1)
    decision = client.act("box-task", x, [1.0])
    assert "session_state" not in repr(decision) and repr(decision).startswith("Decision(")
    weights = firl.skills.numpy_weights(nets["mlp"], activation="tanh")
    assert re.fullmatch(
        r"Weights\(\d+ bytes, format=WEIGHTS_FORMAT_TORCH_SEQUENTIAL_SAFETENSORS, "
        r"activation='tanh'\)",
        repr(weights),
    )
    with client.session("box-task") as session:
        assert repr(session).startswith("<ActSession task='box-task' open")
    assert "closed" in repr(session)
    recording = firl.Recording(steps=[firl.Step([0.0] * OBS, 0)] * 3, seed=4, total_reward=1.0)
    assert repr(recording) == (
        "Recording(steps=3, seed=4, total_reward=1, terminated=False, truncated=False, grid_size=0)"
    )
    assert isinstance(firl.__version__, str) and firl.__version__


# ---------------------------------------------------------------------------- layout


def _package_imports() -> dict[str, set[str]]:
    """Each module of the package and the package modules it imports (imports made only for
    type checking included: they tie two modules together all the same)."""
    root = Path(firl.__file__).parent
    modules: dict[str, tuple[Path, bool]] = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        modules[".".join(("firl", *(parts[:-1] if is_package else parts)))] = (path, is_package)
    edges: dict[str, set[str]] = {}
    for name, (path, is_package) in modules.items():
        package = name if is_package else name.rsplit(".", 1)[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level > 0:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + [node.module or ""])
                base = base.rstrip(".")
                if node.module:
                    deps.add(base)
                else:
                    for alias in node.names:
                        sub = f"{base}.{alias.name}"
                        deps.add(sub if sub in modules else base)
        edges[name] = (deps & modules.keys()) - {name}
    return edges


def test_no_module_of_the_package_imports_one_that_imports_it_back() -> None:
    edges = _package_imports()
    assert "firl.acting" in edges["firl.client"], "the graph reads `from .acting import ...`"

    def reaches(start: str, goal: str) -> bool:
        seen, stack = {start}, [start]
        while stack:
            for nxt in edges[stack.pop()]:
                if nxt == goal:
                    return True
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        return False

    # The package's __init__ imports every module to re-export it; a module importing the
    # package back would be a circle too, and is reported as one.
    circles = sorted((a, b) for a, deps in edges.items() for b in deps if reaches(b, a))
    assert not circles, f"modules that import each other (directly or through others): {circles}"
