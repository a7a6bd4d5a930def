"""Bad input around registered trees: one clear error naming the node or field, and the
executive keeps running (real processes). A tree's parameters are checked with the code and
the wording a skill's are: the messages below are compared with a skill call's."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from btexec.client import BT, ExecutionFailed
from btexec.client.solution import Solution
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc
from btexec.v1 import tree_registry_pb2 as tr
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc

from tests.support.processes import ServerProcess

from .trees import register_greet, task_calling, tree_of

R = bt_pb2.FailureReason


@pytest.fixture
def executive_stub(executive: ServerProcess) -> Iterator[executive_pb2_grpc.ExecutiveServiceStub]:
    with grpc.insecure_channel(executive.address) as channel:
        yield executive_pb2_grpc.ExecutiveServiceStub(channel)


def refused(stub: executive_pb2_grpc.ExecutiveServiceStub, tree: bt_pb2.BehaviorTree) -> str:
    """CreateOperation's INVALID_ARGUMENT message for `tree`."""
    with pytest.raises(grpc.RpcError) as error:
        stub.CreateOperation(executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=30)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT, error.value.details()
    return str(error.value.details())


def register_refused(
    registry: tr_grpc.TreeRegistryStub, tree: bt_pb2.BehaviorTree, code: grpc.StatusCode
) -> str:
    with pytest.raises(grpc.RpcError) as error:
        registry.RegisterTree(tr.RegisterTreeRequest(tree=tree), timeout=30)
    assert error.value.code() == code, error.value.details()
    return str(error.value.details())


def calling_tree(tree_id: str, *calls: str) -> bt_pb2.BehaviorTree:
    """A registered tree `tree_id` whose root Sequence calls each id in `calls`."""
    tree = tree_of(*(task_calling(c, i + 1, f"call {c}") for i, c in enumerate(calls)))
    tree.tree_id = tree_id
    tree.root.id = 99
    return tree


def noop_tree(tree_id: str) -> bt_pb2.BehaviorTree:
    return calling_tree(tree_id, "noop")


def test_static_parameters_of_another_type_are_refused_with_the_skill_wording(
    solution: Solution, executive_stub: executive_pb2_grpc.ExecutiveServiceStub
) -> None:
    register_greet(solution)
    wrong = bt_pb2.Node(id=1, name="greet wrongly")
    wrong.task.call_behavior.skill_id = "greet"
    wrong.task.call_behavior.parameters.Pack(basic_pb2.SleepParams(seconds=1))
    skill_wrong = bt_pb2.Node()
    skill_wrong.CopyFrom(wrong)
    skill_wrong.task.call_behavior.skill_id = "echo"
    tree_message = refused(executive_stub, tree_of(wrong))
    skill_message = refused(executive_stub, tree_of(skill_wrong))
    path = "root.sequence.children[0].task.call_behavior.parameters"
    assert tree_message == (
        f"{path}: tree 'greet' takes btexec.trees.greet.Parameters, got "
        "btexec.examples.v1.SleepParams"
    )
    assert skill_message == (
        f"{path}: skill 'echo' takes btexec.examples.v1.EchoParams, got "
        "btexec.examples.v1.SleepParams"
    )


def test_an_unknown_parameter_path_is_refused_at_create_naming_the_assignment(
    solution: Solution, executive_stub: executive_pb2_grpc.ExecutiveServiceStub
) -> None:
    register_greet(solution)
    message = refused(executive_stub, tree_of(task_calling("greet", 1, nam="'ada'")))
    assert message.startswith(
        "root.sequence.children[0].task.call_behavior.assignments[0].parameter_path: "
    ), message
    assert "nam" in message and "Parameters" in message, message


def test_a_mismatched_parameter_type_fails_the_call_when_it_starts_like_a_skill_call(
    solution: Solution,
) -> None:
    """`times` is an int64: a string assigned to it fails the Task at call time with
    INVALID_PARAMETERS, in the words an echo Task's `number` gets for the same mistake."""
    register_greet(solution)
    failures = []
    for skill, field in (("greet", "times"), ("echo", "number")):
        tree = tree_of(task_calling(skill, 1, f"{skill} with a string", **{field: "'three'"}))
        with pytest.raises(ExecutionFailed) as failed:
            solution.executive.run(tree, timeout=60)
        failure = failed.value.failure
        assert failure is not None
        assert failure.node_name == f"{skill} with a string"  # the calling node, named
        assert failure.failure_reason == R.FAILURE_REASON_INVALID_PARAMETERS
        failures.append(failure.failure_message)
    tree_text, skill_text = failures
    assert tree_text.startswith("assignment to 'times' from ''three'': "), tree_text
    assert skill_text.startswith("assignment to 'number' from ''three'': "), skill_text
    # The same explanation after the field name: "expected <type>, got string 'three'".
    assert tree_text.split(": ", 1)[1].replace("times", "F").replace("int64", "T") == (
        skill_text.split(": ", 1)[1].replace("number", "F").replace("double", "T")
    )


def test_client_side_parameter_types_are_checked_as_for_skills(solution: Solution) -> None:
    greet = register_greet(solution)
    with pytest.raises(TypeError) as tree_error:
        greet(times="three")
    with pytest.raises(TypeError) as skill_error:
        solution.skills.echo(number="three")
    assert "greet" in str(tree_error.value) and "times" in str(tree_error.value)
    assert str(tree_error.value).replace("greet", "S").replace("times", "F").replace(
        "int64", "T"
    ) == str(skill_error.value).replace("echo", "S").replace("number", "F").replace("double", "T")


def test_an_unknown_tree_id_is_refused_naming_the_node(
    executive_stub: executive_pb2_grpc.ExecutiveServiceStub, registry: tr_grpc.TreeRegistryStub
) -> None:
    message = refused(executive_stub, tree_of(task_calling("pick_up", 7, "pick it")))
    assert message == (
        "root.sequence.children[0].task: unknown skill 'pick_up' (not offered by any registered "
        "skill server, and no tree of that id is registered)"
    )


def test_a_deleted_tree_makes_its_callers_unusable_naming_the_node_inside(
    registry: tr_grpc.TreeRegistryStub, executive_stub: executive_pb2_grpc.ExecutiveServiceStub
) -> None:
    registry.RegisterTree(tr.RegisterTreeRequest(tree=noop_tree("inner")), timeout=30)
    registry.RegisterTree(tr.RegisterTreeRequest(tree=calling_tree("outer", "inner")), timeout=30)
    registry.DeleteTree(tr.DeleteTreeRequest(id="inner"), timeout=30)
    message = refused(executive_stub, tree_of(task_calling("outer", 1, "outer")))
    assert message.startswith(
        "root.sequence.children[0].task.called_tree.root.sequence.children[0].task: unknown "
        "skill 'inner'"
    ), message


def test_recursion_is_refused_at_registration(registry: tr_grpc.TreeRegistryStub) -> None:
    itself = register_refused(
        registry, calling_tree("loop", "loop"), grpc.StatusCode.INVALID_ARGUMENT
    )
    assert itself == (
        "tree 'loop': root.sequence.children[0].task: tree 'loop' calls itself: loop -> loop "
        "(recursion between registered trees is refused)"
    )
    registry.RegisterTree(tr.RegisterTreeRequest(tree=noop_tree("b")), timeout=30)
    registry.RegisterTree(tr.RegisterTreeRequest(tree=calling_tree("a", "b")), timeout=30)
    # b replaced by one calling a closes a cycle: a -> b -> a.
    through = register_refused(registry, calling_tree("b", "a"), grpc.StatusCode.INVALID_ARGUMENT)
    assert "tree 'b' calls itself: b -> a -> b" in through, through
    assert through.startswith(
        "tree 'b': root.sequence.children[0].task.called_tree.root.sequence.children[0].task:"
    ), through
    # The refused version did not replace the registered one: b still calls nothing.
    kept = registry.GetTree(tr.GetTreeRequest(id="b"), timeout=30)
    assert list(kept.calls) == [] and kept.tree.root.sequence.children[0].name == "call noop"
    assert list(registry.GetTree(tr.GetTreeRequest(id="a"), timeout=30).calls) == ["b"]


@pytest.mark.parametrize(
    ("change", "code", "message"),
    [
        (lambda t: setattr(t, "tree_id", ""), "INVALID_ARGUMENT", "tree.tree_id: required"),
        (
            lambda t: setattr(t, "tree_id", "pick-up"),
            "INVALID_ARGUMENT",
            "tree.tree_id 'pick-up' must match [a-zA-Z][a-zA-Z0-9_]*",
        ),
        (lambda t: setattr(t, "tree_id", "echo"), "ALREADY_EXISTS", "tree_id 'echo' is a skill"),
        (
            lambda t: t.signature.parameters.add(name="where", type="btexec.v1.Nowhere"),
            "INVALID_ARGUMENT",
            "tree.signature.parameters[0].type: unknown type 'btexec.v1.Nowhere'",
        ),
        (
            lambda t: t.signature.parameters.extend(
                [
                    bt_pb2.TreeField(name="x", type="double"),
                    bt_pb2.TreeField(name="x", type="int64"),
                ]
            ),
            "INVALID_ARGUMENT",
            "tree.signature.parameters[1].name: duplicate field 'x'",
        ),
        (
            lambda t: t.signature.results.add(name="x", type="double"),
            "INVALID_ARGUMENT",
            "tree.signature.return_value_expression: required when the signature declares results",
        ),
        (
            lambda t: setattr(t.signature, "return_value_expression", "1"),
            "INVALID_ARGUMENT",
            "tree.signature.return_value_expression: set, but the signature declares no results",
        ),
        (
            lambda t: t.root.sequence.children[0].task.call_behavior.assignments.add(
                parameter_path="x", cel_expression="params.("
            ),
            "INVALID_ARGUMENT",
            "tree 'bad': root.sequence.children[0].task.call_behavior.assignments[0]."
            "parameter_path",
        ),
    ],
    ids=[
        "no-id",
        "bad-id",
        "skill-id",
        "unknown-type",
        "duplicate-field",
        "results-without-expression",
        "expression-without-results",
        "bad-node",
    ],
)
def test_a_bad_registration_is_refused_naming_the_field(
    registry: tr_grpc.TreeRegistryStub, change: object, code: str, message: str
) -> None:
    tree = noop_tree("bad")
    change(tree)  # type: ignore[operator]
    details = register_refused(registry, tree, getattr(grpc.StatusCode, code))
    assert message in details, details
    names = [t.tree.tree_id for t in registry.ListTrees(tr.ListTreesRequest(), timeout=30).trees]
    assert "bad" not in names  # nothing was registered


def test_unknown_ids_for_get_and_delete_are_not_found(registry: tr_grpc.TreeRegistryStub) -> None:
    registry.RegisterTree(tr.RegisterTreeRequest(tree=noop_tree("known")), timeout=30)
    calls: list[tuple[Any, Any]] = [
        (registry.GetTree, tr.GetTreeRequest(id="nope")),
        (registry.DeleteTree, tr.DeleteTreeRequest(id="nope")),
    ]
    for call, request in calls:
        with pytest.raises(grpc.RpcError) as error:
            call(request, timeout=30)
        assert error.value.code() == grpc.StatusCode.NOT_FOUND
        assert error.value.details() == "tree 'nope' not found (registered: known)"


def test_a_result_that_does_not_fit_fails_the_call_naming_the_field(solution: Solution) -> None:
    solution.register_tree(
        BT.BehaviorTree("wrong", BT.Task(solution.skills.noop(), name="nothing"), tree_id="wrong"),
        results={"count": "int64"},
        return_value="{'count': 'many'}",
    )
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run(BT.Task(solution.skills.wrong(), name="call wrong"), timeout=60)
    failure = failed.value.failure
    assert failure is not None and failure.node_name == "call wrong"
    assert failure.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert failure.failure_message.startswith(
        "tree 'wrong' return_value_expression \"{'count': 'many'}\": parameter 'result.count'"
    ), failure.failure_message


def test_a_call_takes_no_timeout(
    solution: Solution, executive_stub: executive_pb2_grpc.ExecutiveServiceStub
) -> None:
    register_greet(solution)
    node = task_calling("greet", 1, "greet in time")
    node.task.call_behavior.timeout.FromSeconds(5)
    message = refused(executive_stub, tree_of(node))
    assert message.startswith("root.sequence.children[0].task.call_behavior.timeout: 'greet' is")
