"""The frontend's copy of the websocket protocol must match server/protocol.py.

Contract: frontend/protocol.js holds, between a line `// BEGIN PROTOCOL` and a line
`// END PROTOCOL`, one object literal written as JSON (e.g. `export const PROTOCOL = {...};`)
equal to `python -m server.protocol`: {"version": N, "client": {type: [fields]}, "server": {...},
"records": {name: [fields]}} (records: objects nested in messages, such as each of `steps`).
Field order does not matter; names, message types and the version do.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from server.protocol import describe_protocol
from server.settings import REPO_ROOT

PROTOCOL_JS = REPO_ROOT / "frontend" / "protocol.js"
_BLOCK = re.compile(r"^[ \t]*// BEGIN PROTOCOL[ \t]*$(.*?)^[ \t]*// END PROTOCOL[ \t]*$", re.S | re.M)


def mirrored_protocol(path: Path) -> dict[str, Any]:
    """The JSON object between the markers of a protocol.js file."""
    match = _BLOCK.search(path.read_text(encoding="utf-8"))
    assert match, f"{path} has no block between '// BEGIN PROTOCOL' and '// END PROTOCOL'"
    block = match.group(1)
    start, end = block.find("{"), block.rfind("}")
    assert 0 <= start < end, f"{path}: no object literal between the markers"
    try:
        return json.loads(block[start : end + 1])
    except json.JSONDecodeError as exc:
        raise AssertionError(
            f"{path}: the protocol block is not JSON ({exc}); quote keys, no trailing commas"
        ) from None


SIDES = ("client", "server", "records")


def normalised(description: dict[str, Any]) -> dict[str, Any]:
    return {
        "version": description.get("version"),
        **{side: {kind: sorted(fields) for kind, fields in description.get(side, {}).items()} for side in SIDES},
    }


def test_extracts_a_block(tmp_path: Path) -> None:
    sample = tmp_path / "protocol.js"
    expected = describe_protocol()
    sample.write_text(
        f"// generated\n// BEGIN PROTOCOL\nexport const PROTOCOL = {json.dumps(expected)};\n"
        "// END PROTOCOL\nexport function f() {}\n"
    )
    assert normalised(mirrored_protocol(sample)) == normalised(expected)


def test_frontend_mirror_matches_server() -> None:
    if not PROTOCOL_JS.is_file():
        pytest.skip("frontend/protocol.js does not exist yet")
    mirror, server = normalised(mirrored_protocol(PROTOCOL_JS)), normalised(describe_protocol())
    assert mirror["version"] == server["version"], "protocol version differs: bump both sides together"
    for side in SIDES:
        assert set(mirror[side]) == set(server[side]), f"{side} message types differ"
        for kind, fields in server[side].items():
            assert mirror[side][kind] == fields, (
                f"{side} message {kind!r}: frontend {mirror[side][kind]}, server {fields}"
            )
