"""The extractor behind test_grpcurl_doc: it must find commands and reject wrong output."""

from __future__ import annotations

from pathlib import Path

import pytest

from .doc_commands import DocCommand, extract, mismatch

SAMPLE = """\
Some text.

```console
$ echo "a b" \\
    c
a b c
```

```text
$ not a command
```

```console
$ cat > f.json <<'EOF'
{"x": 1}
EOF
$ X=$(printf '%s' '{"y":
  2}')
$ false
[exit status 1]
$ seq 5
1
...
<n>
```
"""


def test_extract_reads_commands_outputs_and_exit_status(tmp_path: Path) -> None:
    path = tmp_path / "doc.md"
    path.write_text(SAMPLE)
    commands = extract(path)
    assert [c.text.splitlines()[0] for c in commands] == [
        'echo "a b" \\',
        "cat > f.json <<'EOF'",
        "X=$(printf '%s' '{\"y\":",
        "false",
        "seq 5",
    ]
    assert commands[0].expected == ["a b c"]
    assert commands[1].text.endswith("\nEOF") and commands[1].expected == []
    assert commands[2].assigns == "X"
    assert commands[3].exit_status == 1
    assert commands[4].trimmed


def test_an_unfinished_command_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "doc.md"
    path.write_text("```console\n$ echo 'open\n```\n")
    with pytest.raises(ValueError, match="never ends"):
        extract(path)


def test_mismatch_accepts_the_right_shape_and_rejects_others() -> None:
    exact = DocCommand("x", 1, ['{"name": "operations/<id>"}', "done"])
    assert mismatch(exact, '{"name": "operations/abc"}\ndone\n') is None
    assert mismatch(exact, '{"name": "jobs/abc"}\ndone\n') is not None
    assert mismatch(exact, '{"name": "operations/abc"}\ndone\nextra\n') is not None
    trimmed = DocCommand("x", 1, ["1", "...", "<n>"])
    assert mismatch(trimmed, "1\n2\n3\n") is None
    assert mismatch(trimmed, "2\n3\n") is not None
    ordered = DocCommand("x", 1, ["b", "...", "a"])
    assert mismatch(ordered, "a\nb\n") is not None
