"""Every message, field, oneof, enum, enum value, service and RPC of protos/btexec/v1 carries a
leading comment (what buf's COMMENTS lint rules require, checked in `make test` too): the API
is documented where its users read it."""

from __future__ import annotations

from tests.docs.proto_comments import elements


def test_the_reading_sees_every_kind_of_element() -> None:
    kinds = {element.kind for element in elements()}
    assert kinds == {"message", "field", "oneof", "enum", "enum value", "service", "rpc"}
    assert len(elements()) > 600


def test_every_element_has_a_comment() -> None:
    bare = [f"protos/{e.file}:{e.line}: {e.kind} {e.name}" for e in elements() if not e.comment]
    assert not bare, "uncommented (say what it means, its units, its default):\n" + "\n".join(bare)
