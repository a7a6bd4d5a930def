"""BT.Retry's backoff: built into RetryNode.backoff, checked before sending, kept by tree files."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
from btexec.client import BT
from btexec.client.tree_files import load_tree, save_tree


def test_backoff_is_built_into_the_retry_message() -> None:
    retry = BT.Retry(
        max_tries=0,
        child=BT.Fail("down"),
        backoff=BT.Retry.Backoff(
            initial_delay=0.25, multiplier=2.0, max_delay=timedelta(seconds=8)
        ),
    )
    backoff = retry.proto().retry.backoff
    assert backoff.initial_delay.ToNanoseconds() == 250_000_000
    assert backoff.multiplier == 2.0
    assert backoff.max_delay.seconds == 8


def test_no_backoff_leaves_the_field_unset_for_the_executive_default() -> None:
    message = BT.Retry(child=BT.Fail("down")).proto().retry
    assert not message.HasField("backoff")
    constant = BT.Retry(child=BT.Fail("x")).set_backoff(BT.Retry.Backoff(1.5)).proto().retry
    assert constant.backoff.multiplier == 1.0 and not constant.backoff.HasField("max_delay")
    back_to_back = BT.Retry(child=BT.Fail("x"), backoff=BT.Retry.Backoff()).proto().retry
    assert back_to_back.HasField("backoff") and back_to_back.backoff.initial_delay.seconds == 0


@pytest.mark.parametrize(
    ("arguments", "says"),
    [
        ({"initial_delay": -1}, r"initial_delay must be seconds .* from 0"),
        ({"initial_delay": "1s"}, r"initial_delay must be seconds"),
        (
            {"initial_delay": 1, "multiplier": 0.5},
            r"multiplier must be a finite number of at least 1",
        ),
        ({"initial_delay": 1, "multiplier": float("nan")}, r"multiplier must be a finite"),
        (
            {"initial_delay": 2, "max_delay": 1},
            r"max_delay \(1.0 s\) is shorter than initial_delay",
        ),
        ({"max_delay": 1e12}, r"max_delay must be seconds"),
    ],
)
def test_a_bad_backoff_is_refused_before_sending(arguments: dict[str, object], says: str) -> None:
    with pytest.raises(ValueError, match=says):
        BT.Retry.Backoff(**arguments)  # type: ignore[arg-type]


def test_a_retry_refuses_what_is_not_a_backoff() -> None:
    with pytest.raises(TypeError, match=r"expected Retry.Backoff"):
        BT.Retry(child=BT.Fail("x"), backoff=0.1)  # type: ignore[arg-type]


@pytest.mark.parametrize("suffix", [".json", ".txtpb"])
def test_tree_files_keep_the_backoff(tmp_path: Path, suffix: str) -> None:
    tree = BT.BehaviorTree(
        "again",
        BT.Retry(child=BT.Fail("x"), backoff=BT.Retry.Backoff(0.5, 3.0, 30.0)),
    )
    path = save_tree(tree, tmp_path / f"tree{suffix}")
    assert "backoff" in path.read_text()
    backoff = load_tree(path).root.retry.backoff
    assert (backoff.initial_delay.nanos, backoff.multiplier, backoff.max_delay.seconds) == (
        500_000_000,
        3.0,
        30,
    )
