"""The client refuses, before sending, a tree no executive could decode (InvalidRequest)."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from btexec.client.depth import MAX_TREE_DEPTH
from btexec.client.errors import InvalidRequest
from btexec.client.flow import Retry, Selector, Sequence
from btexec.client.nodes import Fail, Node
from btexec.client.tree import BehaviorTree, SubTree
from btexec.v1 import executive_pb2


def chain(depth: int, wrap: Callable[[Node], Node]) -> Node:
    node: Node = Fail("bottom")
    for _ in range(depth):
        node = wrap(node)
    return node


def as_request(tree: BehaviorTree) -> executive_pb2.CreateOperationRequest:
    """What the executive decodes: the request's bytes parsed back."""
    data = executive_pb2.CreateOperationRequest(behavior_tree=tree.proto()).SerializeToString()
    return executive_pb2.CreateOperationRequest.FromString(data)


@pytest.mark.parametrize("wrap", [lambda c: Sequence([c]), lambda c: Retry(3, c)])
def test_a_tree_at_the_depth_limit_builds_and_decodes(wrap: Callable[[Node], Node]) -> None:
    request = as_request(BehaviorTree("deep", chain(MAX_TREE_DEPTH, wrap)))
    assert request.behavior_tree.root.WhichOneof("kind") in ("sequence", "retry")


def test_a_tree_past_the_depth_limit_is_invalid_request_naming_the_limit() -> None:
    with pytest.raises(InvalidRequest) as info:
        BehaviorTree("deep", chain(MAX_TREE_DEPTH + 1, lambda c: Sequence([c]))).proto()
    assert f"at most {MAX_TREE_DEPTH} levels deep" in str(info.value)
    assert f"depth {MAX_TREE_DEPTH + 1}" in str(info.value)
    assert "not sent" in str(info.value)


def test_a_node_past_the_limit_is_refused_too() -> None:
    with pytest.raises(InvalidRequest, match=f"at most {MAX_TREE_DEPTH} levels"):
        chain(MAX_TREE_DEPTH + 5, lambda c: Sequence([c])).proto()


def test_subtrees_that_nest_too_many_messages_are_invalid_request_not_decode_error() -> None:
    """SubTree levels take 3 messages each: 40 of them exceed protobuf's 100 before the
    depth limit; protobuf raised a raw DecodeError while building."""
    with pytest.raises(InvalidRequest, match="nest deeper than 100 levels"):
        BehaviorTree("subtrees", chain(40, lambda c: SubTree(c))).proto()


def test_the_last_level_that_decodes_in_a_request_is_checked_exactly() -> None:
    """Selector levels take 3 messages: the client's check is the executive's decoding."""

    def selector(child: Node) -> Node:
        return Selector([("true", child)])

    built = 0
    for depth in range(20, MAX_TREE_DEPTH):
        try:
            as_request(BehaviorTree("selectors", chain(depth, selector)))
        except InvalidRequest as error:
            assert "nest deeper than 100 levels" in str(error)
            break
        built = depth
    assert 25 < built < MAX_TREE_DEPTH - 1
    as_request(BehaviorTree("selectors", chain(built, selector)))  # the deepest still decodes


def test_run_refuses_a_raw_tree_message_too_deep_without_sending() -> None:
    """A hand-built btexec.v1.BehaviorTree is checked as well (nothing reaches the channel:
    it points at a port no one listens on)."""
    import grpc
    from btexec.client.executive import Executive
    from btexec.v1 import behavior_tree_pb2 as bt_pb2

    message = bt_pb2.BehaviorTree(tree_id="raw")
    node = message.root
    for level in range(60):
        node.id = level + 1
        node = node.sequence.children.add()
    node.id = 99
    node.fail.SetInParent()
    with (
        grpc.insecure_channel("127.0.0.1:1") as channel,
        pytest.raises(InvalidRequest, match="nest deeper than 100 levels"),
    ):
        Executive(channel).run_async(message)
