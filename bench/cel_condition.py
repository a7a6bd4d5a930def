"""Benchmark 3 (issue 2): a CEL condition over a protobuf value on the blackboard.

btexec's engine (``compile_expression(...).evaluate_bool(blackboard)``, the blackboard holding
values converted once per write) against bare celpy ``program.evaluate(activation)`` of the
same expression compiled by celpy, over the same already-converted activation. Both see the
same 21 blackboard entries. The ratio is btexec's median µs per evaluation divided by bare
celpy's; target at most 0.1 (issue 10). Also printed: the conversion cost paid once per
write, and the literal fast paths.

The message types (a ``PoseResult`` with a nested ``Pose``) are built at run time from a
descriptor, so the benchmark needs no generated code.

Run: ``.venv/bin/python bench/cel_condition.py [--repeats 7] [--seconds 0.3]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import celpy
from btexec.server.cel import compile_expression
from btexec.server.cel_values import message_to_cel
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

CONDITION = "pose_result.score > 0.75 && pose_result.pose.z < 1.0"

_F = descriptor_pb2.FieldDescriptorProto


def _pose_result_class() -> Any:
    """Builds btexec.bench.v1.PoseResult {double score; Pose pose; int64 stamp_ns; ...}."""
    name = "btexec/bench/v1/cel_condition.proto"
    pool = descriptor_pool.Default()
    try:
        pool.FindFileByName(name)
    except KeyError:
        file = descriptor_pb2.FileDescriptorProto(
            name=name, package="btexec.bench.v1", syntax="proto3"
        )
        pose = file.message_type.add(name="Pose")
        for number, field in enumerate(("x", "y", "z"), start=1):
            pose.field.add(name=field, number=number, type=_F.TYPE_DOUBLE, label=_F.LABEL_OPTIONAL)
        result = file.message_type.add(name="PoseResult")
        result.field.add(name="score", number=1, type=_F.TYPE_DOUBLE, label=_F.LABEL_OPTIONAL)
        result.field.add(
            name="pose",
            number=2,
            type=_F.TYPE_MESSAGE,
            type_name=".btexec.bench.v1.Pose",
            label=_F.LABEL_OPTIONAL,
        )
        result.field.add(name="stamp_ns", number=3, type=_F.TYPE_INT64, label=_F.LABEL_OPTIONAL)
        result.field.add(name="object_id", number=4, type=_F.TYPE_STRING, label=_F.LABEL_OPTIONAL)
        result.field.add(
            name="candidates",
            number=5,
            type=_F.TYPE_MESSAGE,
            type_name=".btexec.bench.v1.Pose",
            label=_F.LABEL_REPEATED,
        )
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("btexec.bench.v1.PoseResult"))


class Blackboard(Mapping[str, Any]):
    """Stand-in for the executive's blackboard: converted values, read by key."""

    def __init__(self, values: dict[str, Any]) -> None:
        self._values = values

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)


def _per_call_us(function: Callable[[], Any], seconds: float) -> float:
    """µs per call over a run of about ``seconds``."""
    calls = 0
    started = time.perf_counter()
    deadline = started + seconds
    while True:
        for _ in range(100):
            function()
        calls += 100
        now = time.perf_counter()
        if now >= deadline:
            return (now - started) / calls * 1e6


def _median(function: Callable[[], Any], repeats: int, seconds: float) -> tuple[float, list[float]]:
    runs = [_per_call_us(function, seconds) for _ in range(repeats)]
    return statistics.median(runs), runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=0.3, help="per repeat and case")
    args = parser.parse_args()

    pose_result_class = _pose_result_class()
    message = pose_result_class(score=0.9, stamp_ns=1_700_000_000_123_456_789, object_id="mug")
    message.pose.x, message.pose.y, message.pose.z = 0.1, 0.2, 0.5
    for i in range(5):
        candidate = message.candidates.add()
        candidate.x, candidate.y, candidate.z = i * 0.1, i * 0.2, i * 0.3

    # The conversion, paid once per blackboard write.
    convert_us, _ = _median(lambda: message_to_cel(message), args.repeats, args.seconds)

    values: dict[str, Any] = {"pose_result": message_to_cel(message)}
    for i in range(20):  # other entries a real run would have
        other = pose_result_class(score=i / 20)
        values[f"estimate_pose_{i:02d}"] = message_to_cel(other)
    values["has_failed"] = celpy.celtypes.BoolType(False)
    blackboard = Blackboard(values)
    activation = dict(values)
    minimal = {"pose_result": values["pose_result"]}  # celpy's best case: only what it reads

    environment = celpy.Environment()
    program = environment.program(environment.compile(CONDITION))
    expression = compile_expression(CONDITION)
    assert bool(program.evaluate(activation)) is True
    assert expression.evaluate_bool(blackboard) is True

    # Interleave the cases so drift on this shared machine hits them alike.
    bare_runs: list[float] = []
    full_runs: list[float] = []
    btexec_runs: list[float] = []
    for _ in range(args.repeats):
        bare_runs.append(_per_call_us(lambda: program.evaluate(minimal), args.seconds))
        full_runs.append(_per_call_us(lambda: program.evaluate(activation), args.seconds))
        btexec_runs.append(_per_call_us(lambda: expression.evaluate_bool(blackboard), args.seconds))
    bare_us = statistics.median(bare_runs)
    full_us = statistics.median(full_runs)
    btexec_us = statistics.median(btexec_runs)

    literal = compile_expression("false")
    key = compile_expression("has_failed")
    literal_us, _ = _median(lambda: literal.evaluate_bool(blackboard), args.repeats, args.seconds)
    key_us, _ = _median(lambda: key.evaluate_bool(blackboard), args.repeats, args.seconds)
    bare_false = environment.program(environment.compile("false"))
    bare_false_us, _ = _median(lambda: bare_false.evaluate({}), args.repeats, args.seconds)

    print(f"condition: {CONDITION}")
    print(f"blackboard: {len(values)} entries; repeats {args.repeats} x {args.seconds} s")
    print(f"conversion per write (message_to_cel, PoseResult + 6 Pose): {convert_us:8.1f} µs")
    rows = [
        ("bare celpy evaluate, activation {pose_result}", bare_us, bare_runs),
        (f"bare celpy evaluate, activation of all {len(values)} entries", full_us, full_runs),
        ("btexec evaluate_bool over the blackboard", btexec_us, btexec_runs),
    ]
    for label, median, runs in rows:
        shown = ", ".join(f"{r:.1f}" for r in runs)
        print(f"{label:<48} median {median:8.1f} µs/eval  (runs {shown})")
    print(
        f"literal 'false': btexec {literal_us:.2f} µs, bare celpy {bare_false_us:.1f} µs; "
        f"bare key 'has_failed': btexec {key_us:.2f} µs"
    )
    ratio = btexec_us / bare_us  # against celpy's best case, the single-entry activation
    print(f"bench cel: ratio {ratio:.2f} (target 0.1)")


if __name__ == "__main__":
    main()
