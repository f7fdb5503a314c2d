"""Schemathesis over an app's OpenAPI document: the one loop the HTTP APIs' tests share."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def assert_no_server_error(
    app: Any,
    operations: set[str],
    *,
    max_examples: int,
    also: Callable[[Any], None] | None = None,
) -> None:
    """Property-based requests from ``app``'s ``/openapi.json``: every one of ``operations``
    (``"GET /path"``) is in the document, and no generated request gets a 5xx. ``also`` checks
    each response further."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    ops = [r.ok() for r in schema.get_all_operations()]
    assert {f"{o.method.upper()} {o.path}" for o in ops} >= operations
    for op in ops:

        @given(case=op.as_strategy())
        @settings(
            max_examples=max_examples,
            deadline=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            response = case.call()
            assert response.status_code < 500, (case.method, case.path, response.text[:300])
            if also is not None:
                also(response)

        check()
