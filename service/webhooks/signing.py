"""Standard Webhooks signatures: webhook-signature = "v1," + base64(HMAC-SHA256(key, f"{id}.{timestamp}.{body}")).

The key is the secret's bytes; a secret written as "whsec_<base64>" (the form Standard Webhooks libraries use) is
the base64-decoded part, so receivers can verify with those libraries as they are."""
from __future__ import annotations

import base64
import hashlib
import hmac


def secret_key(secret: str) -> bytes:
    if secret.startswith("whsec_"):
        return base64.b64decode(secret[len("whsec_"):])
    return secret.encode()


def sign(secret: str, msg_id: str, timestamp: int, body: bytes) -> str:
    mac = hmac.new(secret_key(secret), f"{msg_id}.{timestamp}.".encode() + body, hashlib.sha256).digest()
    return "v1," + base64.b64encode(mac).decode()


def verify(secret: str, msg_id: str, timestamp: int, body: bytes, header: str) -> bool:
    expected = sign(secret, msg_id, timestamp, body)
    return any(hmac.compare_digest(expected, candidate) for candidate in header.split())
