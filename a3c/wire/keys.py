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
import tempfile
from collections.abc import Callable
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


def generate(folder: str, workers: int, log: Callable[[str], None] | None = None
             ) -> list[Path]:
    """Make the learner's pair and ``workers`` worker pairs (existing files are kept). Every
    secret file is 0600 from the moment it exists (made in a private folder, then moved into
    place); an existing secret that others can read is made 0600, and said so."""
    say = log or (lambda text: None)
    root = Path(folder)
    made = []
    (root / "workers").mkdir(parents=True, exist_ok=True)
    (root / "allowed").mkdir(exist_ok=True)
    pairs = [(root, "learner")] + [(root / "workers", f"worker-{i}") for i in range(workers)]
    for where, name in pairs:
        secret = where / f"{name}.key_secret"
        if secret.exists():
            if secret.stat().st_mode & 0o077:
                os.chmod(secret, 0o600)
                say(f"{secret} was readable by others: made it 0600 (a secret key others "
                    "read is no secret: consider making new keys)")
        else:
            _create_pair(where, name)
            made.append(secret)
    for i in range(workers):
        shutil.copyfile(root / "workers" / f"worker-{i}.key", root / "allowed" / f"worker-{i}.key")
    return made


def _create_pair(where: Path, name: str) -> None:
    """``name``.key (0644) and ``name``.key_secret (0600) in ``where``, never readable by others
    on the way: written with umask 077 in a fresh 0700 folder beside them, then renamed."""
    private = Path(tempfile.mkdtemp(dir=where, prefix=".keys-"))
    old = os.umask(0o077)
    try:
        zmq.auth.create_certificates(str(private), name)
    finally:
        os.umask(old)
    try:
        os.replace(private / f"{name}.key_secret", where / f"{name}.key_secret")
        os.chmod(private / f"{name}.key", 0o644)
        os.replace(private / f"{name}.key", where / f"{name}.key")
    finally:
        shutil.rmtree(private, ignore_errors=True)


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
    from zmq.auth.thread import ThreadAuthenticator  # start-up cost (see TYPE_CHECKING above)

    auth = ThreadAuthenticator(ctx)
    auth.start()
    auth.configure_curve(domain="*", location=str(keys.allowed_dir))
    return auth
