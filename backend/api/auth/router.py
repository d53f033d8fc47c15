"""Login, logout, who am I, and the caller's API tokens."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from fastapi.requests import HTTPConnection

from ..config import ApiConfig
from ..deps import SESSION_COOKIE, Config, CurrentUser, Db, Principals
from ..errors import ApiError, not_found
from . import service
from .schemas import LoginIn, LoginOut, NewTokenOut, TokenIn, TokenOut, UserOut

router = APIRouter(prefix="/api/auth", tags=["auth"])


async def login_limiter(conn: HTTPConnection) -> service.LoginLimiter:
    return conn.app.state.login_limiter


Limiter = Annotated[service.LoginLimiter, Depends(login_limiter)]


def _client(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def _cookie_flags(request: Request, config: ApiConfig) -> dict:
    return {"httponly": True, "samesite": "lax", "path": "/",
            "secure": config.cookie_secure or request.url.scheme == "https"}


@router.post("/login", response_model=LoginOut, responses={401: {"description": "wrong credentials"},
                                                           429: {"description": "too many failed logins"}})
def login(body: LoginIn, request: Request, response: Response, db: Db, config: Config, principals: Principals,
          limiter: Limiter):
    """Browser login: sets the HttpOnly session cookie and returns the CSRF token."""
    client = _client(request)
    wait, stamp = limiter.begin(client, body.username)  # counts as a failure until it succeeds
    if wait > 0:
        raise ApiError(429, f"too many failed logins: at most {limiter.max_failures} per {limiter.window:g} s "
                            f"per username and per client address (login_max_failures, login_window_s); "
                            f"try again in {int(wait) + 1} s", "rate_limited",
                       headers={"Retry-After": str(int(wait) + 1)}, limit="login_max_failures",
                       value=limiter.max_failures)
    previous = request.cookies.get(SESSION_COOKIE)
    found = service.log_in(db, body.username, body.password, previous)
    if found is None:
        raise ApiError(401, "wrong username or password", "unauthenticated")
    user, sess, secret = found
    if previous:
        principals.clear()  # the ended session: refused at once in this process
    limiter.succeeded(body.username, client, stamp)
    response.set_cookie(SESSION_COOKIE, secret, max_age=int(service.SESSION_LIFETIME.total_seconds()),
                        **_cookie_flags(request, config))
    return LoginOut(user=UserOut.model_validate(user), csrf_token=sess.csrf_token, auth="session")


@router.post("/logout", status_code=204)
def logout(request: Request, response: Response, user: CurrentUser, db: Db, config: Config,
           principals: Principals):
    sess = getattr(request.state, "session", None)
    if sess is not None:
        service.log_out(db, sess)
        principals.clear()
    response.delete_cookie(SESSION_COOKIE, **_cookie_flags(request, config))
    response.status_code = 204
    return response


@router.get("/me", response_model=LoginOut)
def me(request: Request, user: CurrentUser):
    sess = getattr(request.state, "session", None)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=sess.csrf_token if sess else None,
                    auth=request.state.auth)


@router.get("/tokens", response_model=list[TokenOut])
def list_tokens(user: CurrentUser, db: Db):
    return service.tokens_of(db, user)


@router.post("/tokens", response_model=NewTokenOut, status_code=201)
def new_token(body: TokenIn, user: CurrentUser, db: Db):
    """A new API token for the caller; the secret is in this response only."""
    row, secret = service.issue_token(db, user, body.name)
    return NewTokenOut(**TokenOut.model_validate(row).model_dump(), token=secret)


@router.delete("/tokens/{token_id}", status_code=204)
def revoke_token(token_id: int, user: CurrentUser, db: Db, principals: Principals):
    if not service.revoke_and_commit(db, user, token_id):
        raise not_found(f"token {token_id}")
    principals.clear()  # refused at once here; other processes within its TTL
    return Response(status_code=204)
