"""The wire: the protocol (kinds, encode/decode with validation), payload checks, sockets and
CURVE keys. Nothing here knows about learning."""
