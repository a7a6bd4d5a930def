"""CreateOperation with start is one call, so a start that fails after the create takes the
create back: the caller gets the error and no ACCEPTED operation stays listed.

Why this keeps DESIGN §10: the create was never acknowledged (the answer is the error), so
deleting its row loses nothing anybody was told; and only an operation of which no event
reached the record is deleted (a start refused outright, or one whose first events could not
be written), so nothing the record holds of a run is lost either. One whose start did reach
the record is kept: its run ends FAILED with the reason, in the record (or, if even that
cannot be written, by the next executive's recovery), as after StartOperation.
"""

from __future__ import annotations

from btexec.server.operations import ACCEPTED, Operation, OperationError, OperationManager

TAKEN_BACK = (
    "nothing of its run reached the record: no operation was created (the one created for "
    "this call was deleted, from the record too)"
)


async def taken_back(
    manager: OperationManager, operation: Operation, error: OperationError
) -> OperationError:
    """The error to answer for a create-and-start whose start (or its answer) failed with
    `error`, once the operation is deleted when nothing of its run was committed. If the
    record refuses the deletion too, the error says the record still lists it ACCEPTED
    (an executive restart would reload it so) and how to remove it."""
    if operation.log.committed_sequence:  # its start is in the record: it ends FAILED there
        return error
    ident = operation.id
    if operation.state != ACCEPTED and not operation.finished:
        manager.cancel(ident, "its create-and-start failed")
        await operation.done.wait()
    await manager.forget(ident)  # returns once the record's deletion was attempted
    try:
        kept = await manager.recorded(ident)
    except OperationError as unreadable:
        return OperationError(
            error.kind,
            f"{error.message}; it was deleted, but whether the record still lists it could "
            f"not be read ({unreadable.message}): if it does, delete it (DeleteOperation)",
        )
    if kept:
        return OperationError(
            error.kind,
            f"{error.message}; it could not be deleted from the record either, which lists it "
            "ACCEPTED (an executive restart would reload it so): delete it (DeleteOperation) "
            "once the record can be written",
        )
    return OperationError(error.kind, f"{error.message}; {TAKEN_BACK}")
