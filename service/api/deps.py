"""FastAPI dependencies: the app's state, a DB session per request, the bearer-token check."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from service.errors import Unauthorized
from service.state import ServiceState

_bearer = HTTPBearer(
    auto_error=False, description="Required on write endpoints when SKILLMATCH_TOKENS is set."
)


async def get_state(request: Request) -> ServiceState:
    state: ServiceState = request.app.state.service
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_session(state: StateDep) -> Iterator[Session]:  # sync: runs in the thread pool
    with state.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def token_ok(tokens: list[str], presented: str) -> bool:
    ok = False
    for t in tokens:  # compare against all, in constant time each
        ok |= hmac.compare_digest(t.encode(), presented.encode())
    return ok


async def require_token(
    state: StateDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    tokens = state.settings.tokens
    if not tokens:
        return
    if (
        credentials is None
        or credentials.scheme.lower() != "bearer"
        or not token_ok(tokens, credentials.credentials)
    ):
        raise Unauthorized()


WriteAuth = Depends(require_token)


async def select_auth(
    state: StateDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """/select is a query: open unless SKILLMATCH_PROTECT_SELECT is set (then like writes)."""
    if state.settings.protect_select:
        await require_token(state, credentials)
