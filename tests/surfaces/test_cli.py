"""The btexec command line against a real executive: terminal and plain output, Ctrl-C, errors."""

from __future__ import annotations

import io
import json
import re
import signal
import subprocess
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pexpect  # type: ignore[import-untyped]
import pytest
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.support.processes import BTEXEC, REPO, ServerProcess

from .cli_support import (
    TREES,
    btexec,
    btexec_process,
    cli_env,
    free_port_address,
    operation_state,
    sleep_tree,
    start,
    write_tree,
)

COMMANDS = ["skills", "run", "ops", "events", "blackboard", "cancel", "graph", "health"]
EVENT_LINE = re.compile(
    r"^ *(\d+) \d\d:\d\d:\d\d\.\d{3} "
    r"(operation [A-Z]+|node #\d+ '.*' [A-Z_]+ -> [A-Z_]+( \([A-Z_]+: .*\))?"
    r"|blackboard \S+ (= .+|deleted))$"
)
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _operation_of(text: str) -> str:
    match = re.search(r"operations/[0-9a-f]+", text)
    assert match, f"no operation name in {text!r}"
    return match.group(0)


def _one_clean_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{stderr}"
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help_and_the_address_option(command: str) -> None:
    result = btexec(free_port_address(), command, "--help")
    assert result.status == 0, result.stderr
    assert f"usage: btexec {command}" in result.stdout
    assert "--address HOST:PORT" in result.stdout and "BTEXEC_ADDRESS" in result.stdout
    assert "exit status:" in result.stdout


def test_skills_lists_parameter_and_return_fields(executive: ServerProcess) -> None:
    result = btexec(executive.address, "skills")
    assert result.status == 0, result.stderr
    assert "sleep  (" in result.stdout
    assert "parameters: btexec.examples.v1.SleepParams {seconds: double}" in result.stdout
    assert "returns: btexec.examples.v1.SleepResult {slept_seconds: double}" in result.stdout
    rows = [json.loads(line) for line in btexec(executive.address, "skills", "--json").lines]
    echo = next(row for row in rows if row["id"] == "echo")
    assert echo["parameters"] == [
        "text: string",
        "number: double",
        "flag: bool",
        "values: repeated double",
    ]


def test_run_prints_one_line_per_event_when_not_a_terminal(executive: ServerProcess) -> None:
    # The real executable with its output on a pipe (the other tests run the CLI in-process).
    result = btexec_process(executive.address, "run", str(TREES / "greet.json"))
    assert result.status == 0, result.stderr
    title, *events, summary = result.lines
    assert re.fullmatch(r"operations/\w+: tree 'greet' from .*greet\.json, 3 nodes", title)
    sequences = []
    for line in events:
        match = EVENT_LINE.match(line)
        assert match, f"not an event line: {line!r}"
        sequences.append(int(match.group(1)))
    assert sequences == list(range(1, len(sequences) + 1)) and len(sequences) == 13
    assert "node #3 'nap' RUNNING -> SUCCEEDED" in events[-3]
    assert events[-1].endswith("operation SUCCEEDED")
    assert re.fullmatch(r"operations/\w+ SUCCEEDED in \d+\.\d\d s, 3/3 nodes finished", summary)
    assert "\x1b[" not in result.stdout  # no colour codes in plain output


def test_a_failed_run_names_the_node_and_reason(executive: ServerProcess) -> None:
    result = btexec(executive.address, "run", str(TREES / "failing.txtpb"))
    assert result.status == 1
    line = _one_clean_line(result.stderr)
    assert re.search(
        r"operations/\w+ FAILED at node #3 'grasp': SKILL_ERROR: .*gripper jammed", line
    ), line


def _spawn(address: str, *args: str) -> pexpect.spawn:
    return pexpect.spawn(
        BTEXEC,
        list(args),
        env=cli_env(address),
        cwd=str(REPO),
        dimensions=(40, 120),
        encoding="utf-8",
        timeout=30,
    )


def test_run_on_a_terminal_shows_the_live_tree(executive: ServerProcess) -> None:
    child = _spawn(executive.address, "run", str(TREES / "greet.json"))
    child.logfile_read = transcript = io.StringIO()
    # The nap (1 s) is seen running, marked and timed, while the echo already succeeded ...
    child.expect(r"✔ \S*say hello\S* \S*\[task\]")
    child.expect(r"▶ \S*nap\S*\s*\S*\[task\]\S*\s*\S*sleep -> nap\S*\s*\S*RUNNING\S* \S*\d+\.\d s")
    # ... then it finishes and the summary follows.
    child.expect(r"✔ \S*nap.*?SUCCEEDED")  # lazy: not the summary's SUCCEEDED further on
    child.expect(r"SUCCEEDED\S* in \d+\.\d\d s, 3/3 nodes finished")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0
    seen = transcript.getvalue()
    assert "\x1b[1;33m▶ " in seen  # running: bold yellow, marked
    assert "\x1b[32m✔ " in seen  # succeeded: green
    assert re.search(r"0/5|0/3 nodes finished", ANSI.sub("", seen))  # the count moved from 0


def test_ctrl_c_on_a_terminal_cancels_the_operation(
    executive: ServerProcess, tmp_path: Path
) -> None:
    path = write_tree(tmp_path / "long.json", sleep_tree(600))
    child = _spawn(executive.address, "run", str(path))
    child.expect(r"(operations/[0-9a-f]+)")
    name = child.match.group(1)
    child.expect(r"▶ \S*nap.*RUNNING")
    child.sendintr()
    child.expect(r"cancelled operations/\w+ \(Ctrl-C\); it is CANCELED")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 130
    assert operation_state(executive.address, name) == (
        ex.OPERATION_STATE_CANCELED,
        bt.NODE_STATE_CANCELED,
    )


def test_sigint_without_a_terminal_cancels_too(executive: ServerProcess, tmp_path: Path) -> None:
    path = write_tree(tmp_path / "long.json", sleep_tree(600))
    process = subprocess.Popen(
        [BTEXEC, "run", str(path)],
        env=cli_env(executive.address),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        title = process.stdout.readline()
        for line in process.stdout:
            if "'nap' SELECTED -> RUNNING" in line:
                break
        process.send_signal(signal.SIGINT)
        rest, errors = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, errors
    assert "node #1 'nap' RUNNING -> CANCELED" in rest or "CANCELING -> CANCELED" in rest
    assert "Traceback" not in errors
    assert operation_state(executive.address, _operation_of(title))[0] == (
        ex.OPERATION_STATE_CANCELED
    )


def test_ops_events_blackboard_and_graph_of_a_finished_run(
    executive: ServerProcess, tmp_path: Path
) -> None:
    address = executive.address
    name = _operation_of(btexec(address, "run", str(TREES / "greet.txtpb")).stdout)
    ident = name.removeprefix("operations/")

    listed = [json.loads(line) for line in btexec(address, "ops", "--json").lines]
    assert {"operation": name, "state": "SUCCEEDED", "tree": "greet"}.items() <= next(
        row for row in listed if row["operation"] == name
    ).items()
    table = btexec(address, "ops", "--state", "succeeded", "--tree", "greet")
    assert table.lines[0].split("\t")[:3] == ["OPERATION", "STATE", "TREE"]
    assert any(line.startswith(f"{name}\tSUCCEEDED\tgreet\t") for line in table.lines)
    assert name not in btexec(address, "ops", "--state", "failed").stdout

    events = btexec(address, "events", ident).lines
    assert len(events) == 13 and all(EVENT_LINE.match(line) for line in events)
    greeting = next(line for line in events if " blackboard greeting = " in line)
    assert greeting.endswith(
        """blackboard greeting = {"text":"hello","number":2.0} (by 'say hello' #2)"""
    ), greeting  # the write names the Task that made it
    after = btexec(address, "events", name, "--after", "9", "--json").lines
    assert [json.loads(line)["sequence"] for line in after] == ["10", "11", "12", "13"]
    assert json.loads(after[0])["blackboard"]["key"] == "nap"

    values = json.loads(btexec(address, "blackboard", name).stdout)
    assert values["greeting"] == {"text": "hello", "number": 2.0}
    assert set(values) == {"greeting", "nap"}
    one = json.loads(btexec(address, "blackboard", name, "greeting", "--types").stdout)
    assert one["type"].endswith("btexec.examples.v1.EchoResult")

    svg, dot = tmp_path / "run.svg", tmp_path / "run.dot"
    assert btexec(address, "graph", name, "-o", str(svg)).status == 0
    assert btexec(address, "graph", name, "-o", str(dot)).status == 0
    root = ElementTree.parse(svg).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    texts = [t.text for t in root.iter("{http://www.w3.org/2000/svg}text")]
    assert "nap" in texts and "SUCCEEDED" in texts and f"greet — {name} SUCCEEDED" in texts
    assert 'fillcolor="#b7e4c7"' in dot.read_text()  # the SUCCEEDED colour
    mermaid = btexec(address, "graph", name, "--format", "mermaid").stdout
    assert mermaid.splitlines()[3] == "flowchart TD" and "class n0,n1,n2 succeeded" in mermaid


def test_graph_of_a_failed_run_shows_the_failure(executive: ServerProcess, tmp_path: Path) -> None:
    name = _operation_of(btexec(executive.address, "run", str(TREES / "failing.json")).stderr)
    svg = tmp_path / "failed.svg"
    assert btexec(executive.address, "graph", name, "-o", str(svg)).status == 0
    text = svg.read_text()
    assert "SKILL_ERROR: skill &apos;fail&apos;" in text or "SKILL_ERROR: skill 'fail'" in text
    assert 'fill="#f5b7b1"' in text  # the FAILED colour


def test_events_follow_and_cancel_of_a_running_operation(executive: ServerProcess) -> None:
    address = executive.address
    short = start(address, sleep_tree(0.5, "short nap"))
    followed = btexec(address, "events", short, "--follow")
    assert followed.status == 0 and followed.lines[-1].endswith("operation SUCCEEDED")

    long = start(address, sleep_tree(600))
    so_far = btexec(address, "events", long)
    assert so_far.status == 0 and so_far.lines[0].endswith("operation RUNNING")
    cancelled = btexec(address, "cancel", long)
    assert cancelled.status == 0, cancelled.stderr
    assert cancelled.stdout.strip() == f"{long} CANCELED"
    again = btexec(address, "cancel", long)
    assert again.status == 3 and "cannot cancel" in _one_clean_line(again.stderr)


@pytest.mark.parametrize(
    "tree", sorted(str(p.relative_to(TREES)) for p in TREES.rglob("*") if p.is_file())
)
def test_graph_of_every_demo_tree_file_even_without_an_executive(tree: str, tmp_path: Path) -> None:
    nowhere = free_port_address()
    svg, dot = tmp_path / "tree.svg", tmp_path / "tree.dot"
    for out in (svg, dot):
        result = btexec(nowhere, "graph", str(TREES / tree), "-o", str(out))
        assert result.status == 0, result.stderr
    assert ElementTree.parse(svg).getroot().tag.endswith("svg")
    assert dot.read_text().startswith("digraph btexec {")


# ------------------------------------------------------------------ bad input, every surface


def test_a_malformed_json_tree_file(executive: ServerProcess, tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x", "root": {"id": 1,, }}')
    for address in (executive.address, free_port_address()):
        for command in ("run", "graph"):
            result = btexec(address, command, str(bad))
            assert result.status == 2, result
            line = _one_clean_line(result.stderr)
            assert f"{bad}: not a BehaviorTree in protobuf JSON" in line and "line 1" in line


def test_a_tree_file_with_a_wrong_field_or_suffix(executive: ServerProcess, tmp_path: Path) -> None:
    wrong = tmp_path / "wrong.txtpb"
    wrong.write_text('name: "x"\nroot {\n  id: 1\n  sequenze {}\n}\n')
    line = _one_clean_line(btexec(executive.address, "run", str(wrong)).stderr)
    assert "line 4:3" in line and "sequenze" in line
    yaml = tmp_path / "tree.yaml"
    yaml.write_text("name: x\n")
    result = btexec(executive.address, "run", str(yaml))
    assert result.status == 2 and "unknown tree file suffix '.yaml'" in result.stderr
    missing = btexec(executive.address, "run", str(tmp_path / "none.json"))
    assert missing.status == 2 and "cannot read" in _one_clean_line(missing.stderr)


def test_a_tree_the_executive_refuses(executive: ServerProcess, tmp_path: Path) -> None:
    tree = sleep_tree(1)
    tree.root.task.call_behavior.skill_id = "grasp"
    result = btexec(executive.address, "run", str(write_tree(tmp_path / "grasp.json", tree)))
    assert result.status == 2
    line = _one_clean_line(result.stderr)
    assert "the executive refused the tree" in line and "unknown skill 'grasp'" in line


def test_an_unknown_subcommand() -> None:
    result = btexec(free_port_address(), "frobnicate")
    assert result.status == 2
    line = _one_clean_line(result.stderr)
    assert "frobnicate" in line and "run" in line


def test_bad_arguments_to_a_subcommand() -> None:
    result = btexec(free_port_address(), "ops", "--state", "sleepy")
    assert result.status == 2
    assert "--state 'sleepy': not a state" in _one_clean_line(result.stderr)
    result = btexec(free_port_address(), "events")
    assert result.status == 2 and "OP" in _one_clean_line(result.stderr)


@pytest.mark.parametrize(
    "args",
    [
        ["skills"],
        ["run", str(TREES / "greet.json")],
        ["ops"],
        ["events", "abc"],
        ["blackboard", "abc"],
        ["cancel", "abc"],
        ["graph", "abc"],
        ["health"],
    ],
)
def test_an_unreachable_executive(args: list[str]) -> None:
    address = free_port_address()
    result = btexec(address, *args)
    assert result.status == 3, result
    line = _one_clean_line(result.stderr)
    assert f"cannot reach the executive at {address}" in line, line


def test_health_reports_serving(executive: ServerProcess) -> None:
    result = btexec(executive.address, "health", "--service", "btexec.v1.ExecutiveService")
    assert (result.status, result.stdout) == (0, "SERVING\n")
    missing = btexec(executive.address, "health", "--service", "btexec.v1.Nothing")
    assert missing.status == 1 and "no service 'btexec.v1.Nothing'" in missing.stderr


def test_health_detail_prints_the_diagnostics(executive: ServerProcess) -> None:
    result = btexec(executive.address, "health", "--detail")
    assert result.status == 0, result
    lines = result.stdout.splitlines()
    assert lines[0] == "SERVING"
    lag = r"loop lag: max \d+\.\d ms \(held by the executive \d+\.\d ms\) since .* UTC, "
    assert re.fullmatch(lag + r"last \d+\.\d ms", lines[1]), lines
    assert re.fullmatch(r"operations: \d+ in memory, \d+ live", lines[2])
    assert re.fullmatch(r"memory: \d+ MiB resident", lines[4]), lines


def test_an_unknown_operation(executive: ServerProcess) -> None:
    for command in ("events", "blackboard", "graph"):
        result = btexec(executive.address, command, "operations/nope")
        assert result.status == 3
        assert "nope" in _one_clean_line(result.stderr)
