"""frontend/protocol.js is generated from server/protocol.py, and a drift, limits included, fails.

The guard compares the file's generated block byte for byte with what `python -m server.protocol
--write` would write; it fails (never skips) when the file or its markers are missing.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

from agent.command import MAX_COMMAND_VALUE
from server.jsonsafe import MAX_SEED
from server.protocol import (
    BEGIN_MARKER,
    END_MARKER,
    FRONTEND_PROTOCOL,
    MAX_FPS,
    describe_protocol,
    frontend_block,
    frontend_description,
    frontend_drift,
    write_frontend,
)
from server.settings import REPO_ROOT


def generated_object(text: str) -> dict:
    """The `PROTOCOL` object literal of a protocol.js text (JSON between the markers)."""
    block = text[text.index(BEGIN_MARKER) : text.index(END_MARKER)]
    return json.loads(block[block.index("{") : block.rindex("}") + 1])


def test_frontend_protocol_is_what_the_server_generates() -> None:
    assert FRONTEND_PROTOCOL == REPO_ROOT / "frontend" / "protocol.js"
    assert frontend_drift() is None, frontend_drift()


def test_a_changed_limit_is_drift(tmp_path: Path) -> None:
    copy = tmp_path / "protocol.js"
    shutil.copy(FRONTEND_PROTOCOL, copy)
    text = copy.read_text()
    assert '"maximum": 10000.0' in text  # the fps bound
    copy.write_text(text.replace('"maximum": 10000.0', '"maximum": 20000.0', 1))
    problem = frontend_drift(copy)
    assert problem is not None and "20000.0" in problem and "make protocol" in problem
    # regenerating restores the block and keeps the hand-written code around it
    assert write_frontend(copy) is True
    assert frontend_drift(copy) is None and copy.read_text() == text
    assert write_frontend(copy) is False


def test_a_missing_file_or_block_fails_rather_than_skips(tmp_path: Path) -> None:
    assert "does not exist" in (frontend_drift(tmp_path / "moved.js") or "")
    unmarked = tmp_path / "protocol.js"
    unmarked.write_text("export const PROTOCOL = {};\n")
    assert "no block" in (frontend_drift(unmarked) or "")


def test_the_block_holds_every_field_and_its_bounds() -> None:
    description = frontend_description()
    names = describe_protocol()
    for side in ("client", "server", "records"):
        assert {kind: list(fields) for kind, fields in description[side].items()} == names[side]
    start = description["client"]["start"]
    assert start["desired_return"]["items"]["maximum"] == MAX_COMMAND_VALUE
    assert start["desired_return"]["items"]["minimum"] == -MAX_COMMAND_VALUE
    assert start["seed"]["anyOf"][0]["maximum"] == MAX_SEED
    assert start["fps"]["anyOf"][0]["maximum"] == MAX_FPS
    assert description["server"]["hello"]["limits"] == {"record": "limits"}
    assert description["server"]["steps"]["steps"]["items"] == {"record": "step"}
    assert "busy" in description["error_codes"]
    assert description["done_reasons"] == ["terminated", "truncated", "stopped"]
    assert generated_object(frontend_block()) == description


def test_every_error_code_has_words_in_the_page() -> None:
    text = FRONTEND_PROTOCOL.read_text()
    table = text[text.index("export const ERROR_TEXT") :]
    table = table[: table.index("};")]
    keys = set(re.findall(r"^\s+(\w+):", table, re.M))
    assert set(frontend_description()["error_codes"]) <= keys


def test_the_check_command_passes_on_the_repository() -> None:
    ok = subprocess.run([sys.executable, "-m", "server.protocol", "--check"], capture_output=True, cwd=REPO_ROOT)
    assert ok.returncode == 0, ok.stderr
