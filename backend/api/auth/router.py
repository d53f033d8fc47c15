"""Login, logout, who am I, and the caller's API tokens."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter, Request, Response

from ...db.models import ApiToken
from ..deps import SESSION_COOKIE, CurrentUser, Db
from ..errors import ApiError, not_found
from . import service
from .schemas import LoginIn, LoginOut, NewTokenOut, TokenIn, TokenOut, UserOut

router = APIRouter(prefix="/api/auth", tags=["auth"])


def _client(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def _cookie_flags(request: Request) -> dict:
    return {"httponly": True, "samesite": "lax", "path": "/",
            "secure": request.app.state.config.cookie_secure or request.url.scheme == "https"}


@router.post("/login", response_model=LoginOut, responses={401: {"description": "wrong credentials"},
                                                           429: {"description": "too many failed logins"}})
def login(body: LoginIn, request: Request, response: Response, db: Db):
    """Browser login: sets the HttpOnly session cookie and returns the CSRF token."""
    limiter: service.LoginLimiter = request.app.state.login_limiter
    client = _client(request)
    wait, stamp = limiter.begin(client, body.username)  # counts as a failure until it succeeds
    if wait > 0:
        raise ApiError(429, f"too many failed logins: at most {limiter.max_failures} per {limiter.window:g} s "
                            f"per username and per client address (login_max_failures, login_window_s); "
                            f"try again in {int(wait) + 1} s", "rate_limited",
                       headers={"Retry-After": str(int(wait) + 1)}, limit="login_max_failures",
                       value=limiter.max_failures)
    user = service.authenticate(db, body.username, body.password)
    if user is None:
        db.commit()
        raise ApiError(401, "wrong username or password", "unauthenticated")
    # Against session fixation: a session the browser brought along ends here; the
    # login always issues a new secret.
    previous = request.cookies.get(SESSION_COOKIE)
    if previous:
        service.end_session_by_cookie(db, previous)
    sess, secret = service.create_session(db, user)
    db.commit()
    if previous:
        request.app.state.principals.clear()  # the ended session: refused at once in this process
    limiter.succeeded(body.username, client, stamp)
    response.set_cookie(SESSION_COOKIE, secret, max_age=int(service.SESSION_LIFETIME.total_seconds()),
                        **_cookie_flags(request))
    return LoginOut(user=UserOut.model_validate(user), csrf_token=sess.csrf_token, auth="session")


@router.post("/logout", status_code=204)
def logout(request: Request, response: Response, user: CurrentUser, db: Db):
    sess = getattr(request.state, "session", None)
    if sess is not None:
        service.end_session(db, sess)
        db.commit()
        request.app.state.principals.clear()
    response.delete_cookie(SESSION_COOKIE, **_cookie_flags(request))
    response.status_code = 204
    return response


@router.get("/me", response_model=LoginOut)
def me(request: Request, user: CurrentUser):
    sess = getattr(request.state, "session", None)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=sess.csrf_token if sess else None,
                    auth=request.state.auth)


@router.get("/tokens", response_model=list[TokenOut])
def list_tokens(user: CurrentUser, db: Db):
    return db.scalars(sa.select(ApiToken).where(ApiToken.user_id == user.id).order_by(ApiToken.id)).all()


@router.post("/tokens", response_model=NewTokenOut, status_code=201)
def new_token(body: TokenIn, user: CurrentUser, db: Db):
    """A new API token for the caller; the secret is in this response only."""
    row, secret = service.create_token(db, user, body.name)
    db.commit()
    return NewTokenOut(**TokenOut.model_validate(row).model_dump(), token=secret)


@router.delete("/tokens/{token_id}", status_code=204)
def revoke_token(token_id: int, request: Request, user: CurrentUser, db: Db):
    if not service.revoke_token(db, user, token_id):
        raise not_found(f"token {token_id}")
    db.commit()
    request.app.state.principals.clear()  # refused at once here; other processes within its TTL
    return Response(status_code=204)
