"""The digital I/O bank: eight named inputs that can be forced, eight outputs.

The scene senses the unforced inputs (safety, part held, tray present, all parts in the tray);
the bank owns the forcing, the outputs and the checks on their indices.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from btexec.v1 import world_pb2 as pb
from btexec.world.errors import ErrorKind, WorldError

INPUT_NAMES = (
    "safety_ok",
    "part_in_gripper",
    "tray_present",
    "all_parts_in_tray",
    "spare_4",
    "spare_5",
    "spare_6",
    "spare_7",
)
OUTPUT_COUNT = 8


class IoBank:
    """Inputs read through `sense` unless forced; outputs all off at first."""

    def __init__(self, sense: Callable[[int], bool]) -> None:
        self._sense = sense
        self.forced_inputs: dict[int, bool] = {}
        self.outputs = [False] * OUTPUT_COUNT

    def input_value(self, index: int) -> bool:
        if index in self.forced_inputs:
            return self.forced_inputs[index]
        return self._sense(index)

    def read_io(self) -> pb.DigitalIo:
        return pb.DigitalIo(
            inputs=[
                pb.DigitalInput(
                    index=i, name=name, value=self.input_value(i), forced=i in self.forced_inputs
                )
                for i, name in enumerate(INPUT_NAMES)
            ],
            outputs=self.outputs,
        )

    def write_outputs(self, values: Sequence[pb.OutputValue]) -> pb.DigitalIo:
        for n, v in enumerate(values):
            if v.index >= OUTPUT_COUNT:
                raise WorldError(
                    ErrorKind.INVALID_ARGUMENT,
                    f"outputs[{n}].index={v.index}: the bank has outputs 0..{OUTPUT_COUNT - 1}",
                )
        for v in values:
            self.outputs[v.index] = v.value
        return self.read_io()

    def force_inputs(self, forces: Sequence[pb.InputForce]) -> pb.DigitalIo:
        for n, f in enumerate(forces):
            if f.index >= len(INPUT_NAMES):
                raise WorldError(
                    ErrorKind.INVALID_ARGUMENT,
                    f"inputs[{n}].index={f.index}: the bank has inputs 0..{len(INPUT_NAMES) - 1}",
                )
        for f in forces:
            if f.release:
                self.forced_inputs.pop(f.index, None)
            else:
                self.forced_inputs[f.index] = f.value
        return self.read_io()
