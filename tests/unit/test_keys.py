"""CURVE secret files are never readable by others: not while they are made, not when an
existing one was (issue: keys were written 0644 and chmodded only at the end, and an existing
0644 secret was left as it was)."""

from __future__ import annotations

import os
import stat

import zmq.auth

from a3c.wire import keys as K


def test_no_secret_is_ever_readable_by_others_while_keys_are_made(tmp_path, monkeypatch):
    seen = []
    real = zmq.auth.create_certificates

    def watched(where, name):
        made = real(where, name)
        # everything a secret could be read through, right after it is written
        for path in tmp_path.rglob("*"):
            mode = stat.S_IMODE(path.stat().st_mode)
            if path.name.endswith(".key_secret"):
                seen.append((path.name, mode))
                assert mode & 0o077 == 0, (path, oct(mode))
        return made

    monkeypatch.setattr(zmq.auth, "create_certificates", watched)
    made = K.generate(str(tmp_path), 2)
    assert len(made) == 3 and len(seen) >= 3
    for secret in made:
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600
        public = secret.with_name(secret.name.replace(".key_secret", ".key"))
        assert stat.S_IMODE(public.stat().st_mode) == 0o644
    assert not list(tmp_path.rglob(".keys-*"))  # the private folders are gone


def test_an_existing_readable_secret_is_made_private_and_said(tmp_path):
    K.generate(str(tmp_path), 1)
    secret = tmp_path / "workers" / "worker-0.key_secret"
    before = secret.read_bytes()
    os.chmod(secret, 0o644)
    said = []
    assert K.generate(str(tmp_path), 1, log=said.append) == []  # nothing new made
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600 and secret.read_bytes() == before
    assert len(said) == 1 and "was readable by others: made it 0600" in said[0]
