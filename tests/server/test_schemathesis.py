"""A schema-driven sweep of the REST API: whatever the OpenAPI schema allows (and much it does
not: schemathesis also sends negative cases), the server answers without a 5xx, with a documented
status, content type and body, and rejects what the schema forbids.

`positive_data_acceptance` is left out on purpose: some limits are only known at run time (a
checkpoint's number of objectives, the server's maximum horizon), so a schema-valid command can
rightly get a 422.

The operations are swept from a fixture-built app with hypothesis directly, because
schemathesis's lazy pytest integration does not run under pytest 9.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import checks
from server_helpers import CCDST, Trained

from server.app import create_app
from server.settings import Settings

EXAMPLES_PER_OPERATION = 30
CHECKS = [
    checks.not_a_server_error,
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_headers_conformance,
    checks.response_schema_conformance,
    checks.negative_data_rejection,
]


REAL_IDS = {"checkpoint_id": CCDST, "run_id": "ccdst-run"}


def _sweep(operation: Any, checks: list[Any]) -> int:
    calls = 0

    @given(case=operation.as_strategy(), use_real_ids=st.booleans())
    @settings(
        max_examples=EXAMPLES_PER_OPERATION, deadline=None, suppress_health_check=list(HealthCheck), database=None
    )
    def check(case: Any, use_real_ids: bool) -> None:
        nonlocal calls
        if use_real_ids and case.path_parameters:  # random ids almost never name a real checkpoint or run
            case.path_parameters.update({k: v for k, v in REAL_IDS.items() if k in case.path_parameters})
        case.call_and_validate(checks=checks)
        calls += 1

    check()
    return calls


@pytest.mark.slow
def test_api_has_no_server_errors(trained: Trained, tmp_path: Path) -> None:
    # max_training_runs=0: generated bodies must not spawn trainers (the 202 path is tested in
    # test_runs_api); no token, so every operation is reachable past authentication.
    settings_ = Settings(
        checkpoints_dir=trained.checkpoints_dir,
        store_path=trained.store_path,
        frontend_dir=tmp_path / "no-frontend",
        allowed_hosts=["*"],
        max_training_runs=0,
    )
    app = create_app(settings_)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 12
    try:
        for operation in operations:
            assert _sweep(operation, CHECKS) > 0, operation.label
    finally:
        app.state.services.close()
