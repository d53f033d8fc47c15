"""`refpath user add|list|token`: accounts of the server's database."""

from __future__ import annotations

import sys

import typer

from ._common import fail, print_json, user_errors

user_app = typer.Typer(help="Server accounts: add users, list them, make API tokens.", no_args_is_help=True)


def _db():
    """The settings' database, migrated to the current schema."""
    from ..db import get_engine, migrate

    migrate.upgrade()
    return get_engine()


@user_app.command("add")
def add(username: str = typer.Argument(..., help="login name"),
        role: str = typer.Option("viewer", help="admin | supervisor | submitter | viewer"),
        password: str | None = typer.Option(None, help="password (default: asked for on a terminal)"),
        no_password: bool = typer.Option(False, "--no-password", help="an account for API tokens only"),
        as_json: bool = typer.Option(False, "--json")) -> None:
    """Create a user."""
    from ..api.auth import service
    from ..db import session_scope

    if password is None and not no_password:
        if not sys.stdin.isatty():
            fail("give --password or --no-password (no terminal to ask on)")
        password = typer.prompt("password", hide_input=True, confirmation_prompt=True)
    with user_errors(), session_scope(_db()) as s:
        u = service.create_user(s, username, role, password)
        out = {"id": u.id, "username": u.username, "role": u.role, "has_password": password is not None}
    if as_json:
        print_json(out)
    else:
        typer.echo(f"user {username!r} ({role}) created")


@user_app.command("list")
def list_(as_json: bool = typer.Option(False, "--json")) -> None:
    """List users with their role and number of live API tokens."""
    import sqlalchemy as sa

    from ..db import session_scope
    from ..db.models import ApiToken, User

    with session_scope(_db()) as s:
        n_tok = dict(s.execute(sa.select(ApiToken.user_id, sa.func.count()).where(ApiToken.revoked_at.is_(None))
                               .group_by(ApiToken.user_id)).all())
        users = [{"id": u.id, "username": u.username, "role": u.role, "active": u.active,
                  "tokens": n_tok.get(u.id, 0), "created_at": u.created_at.isoformat()}
                 for u in s.scalars(sa.select(User).order_by(User.id))]
    if as_json:
        print_json({"users": users})
        return
    from rich.console import Console
    from rich.table import Table

    t = Table("id", "username", "role", "active", "tokens", "created")
    for u in users:
        t.add_row(str(u["id"]), u["username"], u["role"], "yes" if u["active"] else "no", str(u["tokens"]),
                  u["created_at"][:19])
    Console().print(t)


@user_app.command("token")
def token(username: str = typer.Argument(...), name: str = typer.Option("cli", help="label of the token"),
          as_json: bool = typer.Option(False, "--json")) -> None:
    """Make an API token for USERNAME and print it (this is the only time it is shown)."""
    from ..api.auth import service
    from ..db import session_scope

    with session_scope(_db()) as s:
        u = service.get_user(s, username)
        if u is None:
            fail(f"no user {username!r}")
        row, secret = service.create_token(s, u, name)
        out = {"username": username, "token": secret, "id": row.id, "name": row.name, "prefix": row.prefix}
    if as_json:
        print_json(out)
    else:
        typer.echo(secret)


def register(app: typer.Typer) -> None:
    app.add_typer(user_app, name="user")
