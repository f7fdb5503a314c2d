"""Schemathesis over an app's OpenAPI document: the one loop the HTTP APIs' tests share."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def assert_no_server_error(
    app: Any,
    operations: set[str],
    *,
    max_examples: int,
    headers: dict[str, str] | None = None,
    also: Callable[[Any], None] | None = None,
) -> None:
    """Property-based requests from ``app``'s ``/openapi.json``, in process (ASGI, no
    network): every one of ``operations`` (``"GET /path"``) is in the document, and no
    generated request gets a 5xx (schemathesis's ``not_a_server_error`` check).

    Each operation gets ``max_examples`` requests that fit the schema and, where it takes any
    input, as many that do not (schemathesis's positive and negative modes), derandomized so
    a run is repeatable. ``headers`` go with every request (a bearer token, say); ``also``
    checks each response further."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from schemathesis.checks import not_a_server_error
    from schemathesis.generation.modes import GenerationMode

    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    ops = [r.ok() for r in schema.get_all_operations()]
    assert {f"{o.method.upper()} {o.path}" for o in ops} >= operations
    for op in ops:
        takes_input = any(
            len(p) for p in (op.body, op.query, op.path_parameters, op.headers, op.cookies)
        )
        modes = [GenerationMode.POSITIVE] + ([GenerationMode.NEGATIVE] if takes_input else [])
        for mode in modes:

            @given(case=op.as_strategy(generation_mode=mode))
            @settings(
                max_examples=max_examples,
                deadline=None,
                derandomize=True,
                database=None,
                suppress_health_check=list(HealthCheck),
            )
            def check(case: Any) -> None:
                response = case.call_and_validate(headers=headers, checks=[not_a_server_error])
                if also is not None:
                    also(response)

            check()
