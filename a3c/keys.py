"""CURVE keys: generation, and loading them for the learner and for workers.

Layout made by ``a3c keys generate DIR --workers N``::

    DIR/learner.key, DIR/learner.key_secret      the learner's pair (workers need learner.key)
    DIR/workers/worker-<i>.key[_secret]          one pair per worker
    DIR/allowed/worker-<i>.key                   the learner's allowlist of worker public keys

The learner authenticates with a ZAP handler (``zmq.auth``) that admits only public keys found
in ``allowed/``; an unlisted or keyless client never completes the handshake, so it receives
nothing and changes nothing.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import zmq
import zmq.auth

if TYPE_CHECKING:  # a tenth of a second to import: only the learner with --keys needs it
    from zmq.auth.thread import ThreadAuthenticator

from a3c.errors import UserError


@dataclass
class ServerKeys:
    public: bytes
    secret: bytes
    allowed_dir: Path


@dataclass
class ClientKeys:
    public: bytes
    secret: bytes
    server_public: bytes


def generate(folder: str, workers: int) -> list[Path]:
    """Make the learner's pair and ``workers`` worker pairs (existing files are kept)."""
    root = Path(folder)
    made = []
    (root / "workers").mkdir(parents=True, exist_ok=True)
    (root / "allowed").mkdir(exist_ok=True)
    if not (root / "learner.key_secret").exists():
        zmq.auth.create_certificates(str(root), "learner")
        made.append(root / "learner.key_secret")
    for i in range(workers):
        name = f"worker-{i}"
        if not (root / "workers" / f"{name}.key_secret").exists():
            zmq.auth.create_certificates(str(root / "workers"), name)
            made.append(root / "workers" / f"{name}.key_secret")
        shutil.copyfile(root / "workers" / f"{name}.key", root / "allowed" / f"{name}.key")
    for secret in made:
        os.chmod(secret, 0o600)
    return made


def _load(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
    if not path.is_file():
        raise UserError(f"key file {path} does not exist (make keys with: a3c keys generate DIR)")
    try:
        public, private = zmq.auth.load_certificate(str(path))
    except (ValueError, OSError) as e:
        raise UserError(f"key file {path} is not a CURVE certificate: {e}") from None
    if secret and private is None:
        raise UserError(f"{path} holds no secret key")
    return public, private


def server_keys(folder: str) -> ServerKeys:
    """The learner's key pair and allowlist from a keys folder."""
    root = Path(folder)
    public, secret = _load(root / "learner.key_secret", secret=True)
    allowed = root / "allowed"
    if not allowed.is_dir() or not any(allowed.glob("*.key")):
        raise UserError(f"{allowed} holds no worker public keys: no worker could connect")
    assert secret is not None
    return ServerKeys(public, secret, allowed)


def client_keys(folder: str, name: str) -> ClientKeys:
    """Worker ``name``'s key pair and the learner's public key from a keys folder."""
    root = Path(folder)
    public, secret = _load(root / "workers" / f"{name}.key_secret", secret=True)
    server_public, _ = _load(root / "learner.key", secret=False)
    assert secret is not None
    return ClientKeys(public, secret, server_public)


def start_authenticator(ctx: zmq.Context, keys: ServerKeys) -> ThreadAuthenticator:
    """A ZAP handler thread admitting only the allowlisted worker keys (stop() it at exit)."""
    from zmq.auth.thread import ThreadAuthenticator

    auth = ThreadAuthenticator(ctx)
    auth.start()
    auth.configure_curve(domain="*", location=str(keys.allowed_dir))
    return auth
