"""Reliability test 7 (docs/reliability.md): schemathesis against the live station's OpenAPI
schema (a real station over a real zenoh session with a real vehicle), positive and negative
cases, seeded and bounded: no 5xx, every negative case rejected with a 4xx, every response as
the schema says.

Driven through schemathesis's Python API and hypothesis directly (its pytest plugin does not
load under this pytest version)."""

from __future__ import annotations

import time
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode, checks

from tests.reliability.helpers import AUTH

EXAMPLES = 30
"""Per operation and mode: bounds the test to well under a minute."""


def test_7_schemathesis_against_the_station_schema(openapi: Any) -> None:
    """7. Every operation with generated valid and invalid requests, token sent: no 5xx, every
    negative case a 4xx, responses conform to the schema (schemathesis's default checks)."""
    calls = skipped = 0
    ops = [r.ok() for r in openapi.get_all_operations()]
    t0 = time.monotonic()
    for op in ops:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

            @settings(
                max_examples=EXAMPLES,
                derandomize=True,
                database=None,
                deadline=None,
                suppress_health_check=list(HealthCheck),
            )
            @given(case=op.as_strategy(generation_mode=mode))
            def run(case: Any) -> None:
                nonlocal calls
                response = case.call(headers=AUTH)
                calls += 1
                assert response.status_code < 500, (case.method, case.path, response.text)
                # schemathesis's checks: not_a_server_error, negative_data_rejection (an invalid
                # request must get a 4xx), response_schema_conformance, status codes, headers...
                # but not positive_data_acceptance: a schema-valid request may still be refused
                # with a documented 4xx (cross-field rules give 422, a running run 409)
                case.validate_response(
                    response, headers=AUTH, excluded_checks=[checks.positive_data_acceptance]
                )

            try:
                run()
            except Unsatisfiable:
                # no parameters or body to make invalid (e.g. GET /api/health)
                assert mode is GenerationMode.NEGATIVE, op.label
                skipped += 1
    print(
        f"\n[7] {len(ops)} operations ({skipped} without anything to make invalid), {calls} "
        f"requests in {time.monotonic() - t0:.0f} s: no 5xx, negatives 4xx, schema conformant"
    )
