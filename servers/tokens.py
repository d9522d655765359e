"""Bearer tokens for HTTP: each bound to one role and arm, stored only as a hash in the lab.

A token reads ``ndt_<id>_<secret>``. ``nodrift token create`` prints it once; the lab keeps
``sha256(token)``, the role, the arm and the times. Over HTTP the role of a request comes from its
token and nothing else.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from pathlib import Path

from mcp.server.auth.provider import AccessToken
from pydantic import BaseModel

import sqlstore
from servers.audit import now_iso
from servers.errors import ServersError

PREFIX = "ndt_"


class TokenError(ServersError):
    """A token operation that cannot be done."""


class TokenInfo(BaseModel):
    id: str
    role: str
    arm: str
    created: str
    revoked: str | None = None


def _hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _create_tokens(db: sqlstore.Database) -> None:
    db["tokens"].create({"id": str, "hash": str, "role": str, "arm": str, "created": str, "revoked": str}, pk="id",
                        if_not_exists=True)


# auth.db files from before sqlstore have the table without a record of it, hence if_not_exists in 0001.
SCHEMA = sqlstore.Migrations("servers.tokens", sqlstore.Migration("0001_tokens", _create_tokens))
"""The token store's named migrations in auth.db, in order (never edit one that shipped; add the next)."""


class TokenStore:
    def __init__(self, path: Path | str):
        self._db = sqlstore.connect(path, busy_timeout_s=30, what=f"the token store {path}")
        self._lock = self._db.lock
        SCHEMA.apply(self._db)

    def create(self, role: str, arm: str) -> tuple[str, TokenInfo]:
        """A new token for (role, arm); returns the token text (shown once) and its record."""
        token_id = secrets.token_hex(4)
        token = f"{PREFIX}{token_id}_{secrets.token_urlsafe(32)}"
        info = TokenInfo(id=token_id, role=role, arm=arm, created=now_iso())
        with self._lock:
            self._db["tokens"].insert({**info.model_dump(), "hash": _hash(token)})
        return token, info

    def revoke(self, token_or_id: str) -> TokenInfo:
        token_id = token_or_id.removeprefix(PREFIX).split("_", 1)[0]
        with self._lock:
            rows = list(self._db["tokens"].rows_where("id = ?", [token_id]))
            if not rows:
                raise TokenError(f"no token with id {token_id!r}; `nodrift token list` shows the ids")
            if not rows[0]["revoked"]:
                self._db["tokens"].update(token_id, {"revoked": now_iso()})
            row = self._db["tokens"].get(token_id)
        return TokenInfo(**{k: row[k] for k in TokenInfo.model_fields})

    def list(self) -> list[TokenInfo]:
        with self._lock:
            rows = list(self._db["tokens"].rows_where(order_by="created"))
        return [TokenInfo(**{k: row[k] for k in TokenInfo.model_fields}) for row in rows]

    def lookup(self, token: str) -> TokenInfo | None:
        """The live token's record, or None for an unknown, malformed or revoked token."""
        if not token.startswith(PREFIX) or "_" not in token[len(PREFIX):]:
            return None
        token_id = token[len(PREFIX):].split("_", 1)[0]
        with self._lock:
            rows = list(self._db["tokens"].rows_where("id = ?", [token_id]))
        if not rows or rows[0]["revoked"] or not hmac.compare_digest(rows[0]["hash"], _hash(token)):
            return None
        return TokenInfo(**{k: rows[0][k] for k in TokenInfo.model_fields})


class LabTokenVerifier:
    """The SDK's `TokenVerifier` over a lab's token store: role and arm travel as scopes."""

    def __init__(self, store: TokenStore):
        self.store = store

    async def verify_token(self, token: str) -> AccessToken | None:
        info = self.store.lookup(token)
        if info is None:
            return None
        return AccessToken(token=token, client_id=f"token:{info.id}", scopes=[f"role:{info.role}", f"arm:{info.arm}"])


def identity_from_scopes(scopes: list[str]) -> tuple[str, str] | None:
    values = dict(s.split(":", 1) for s in scopes if ":" in s)
    if "role" in values and "arm" in values:
        return values["role"], values["arm"]
    return None
