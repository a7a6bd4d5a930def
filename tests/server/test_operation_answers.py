"""operation_answer is record_message without the tree copy: the same answer, byte for byte
once parsed, for every state (the tree is spliced into the metadata's wire form)."""

from __future__ import annotations

import pytest
from btexec.server.services.messages import record_message
from btexec.server.services.operation_answers import operation_answer
from btexec.server.store.base import OperationRecord
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from .scripted import seq, task, tree


@pytest.mark.parametrize(
    "state",
    [
        ex.OPERATION_STATE_ACCEPTED,
        ex.OPERATION_STATE_RUNNING,
        ex.OPERATION_STATE_SUCCEEDED,
        ex.OPERATION_STATE_FAILED,
        ex.OPERATION_STATE_CANCELED,
    ],
)
def test_the_answer_is_the_record_message(state: int) -> None:
    shown = tree(seq(*(task("echo", text=f"t{i}") for i in range(300))))  # > 127 bytes long
    shown.root.state = bt.NODE_STATE_RUNNING
    record = OperationRecord(
        operation_id="abc",
        tree=shown,
        state=state,
        create_time=1.5,
        start_time=2.5,
        end_time=3.5 if state >= ex.OPERATION_STATE_SUCCEEDED else None,
        execution=2,
        last_sequence=77,
        failure=ex.NodeFailure(node_id=3, failure_message="no")
        if state == ex.OPERATION_STATE_FAILED
        else None,
        blackboard_keys=["a", "b"],
        creator="alice",
    )
    expected, got = record_message(record), operation_answer(record)
    assert got.SerializeToString() == expected.SerializeToString()  # byte for byte
    assert got == expected
    metadata, wanted = ex.RunMetadata(), ex.RunMetadata()
    assert got.metadata.Unpack(metadata) and expected.metadata.Unpack(wanted)
    assert metadata == wanted and metadata.behavior_tree == shown
    got.ClearField("metadata")
    expected.ClearField("metadata")
    assert got == expected
    assert record.tree is shown and record.tree == shown  # the record is left as it was
