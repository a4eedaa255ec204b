"""The AES transport older SMART firmware speaks: an RSA key exchange, a login, then encrypted passthrough.

Everything is JSON posted to ``/app``:

1. ``handshake {"key": PEM}``: the client's RSA public key; the plug answers a
   fresh AES-128 key and IV, encrypted to that key (PKCS#1 v1.5), and a
   session cookie.
2. ``securePassthrough {"request": base64(AES-CBC(json))}`` carries every
   request after that, the answer likewise in ``{"response": ...}``. The first
   is ``login_device``: the username as base64 of its SHA-1 in hex, the
   password the same way (``password2``, login version 2) or plain base64
   (``password``, version 1). The plug answers a token, which later requests
   carry in the URL.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
from typing import Any, Final

from cryptography.hazmat.primitives import padding, serialization
from cryptography.hazmat.primitives.asymmetric import padding as asymmetric_padding
from cryptography.hazmat.primitives.asymmetric.rsa import RSAPublicKey
from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

#: SMART error codes of this transport (python-kasa's names).
ERR_LOGIN: Final = -1501
ERR_AES_DECODE: Final = -1005
ERR_SESSION: Final = 9999  # SESSION_TIMEOUT_ERROR: python-kasa handshakes again


class AesSession:
    """One client's session: its AES key and IV, and its token once it logged in."""

    def __init__(self, public_key_pem: str) -> None:
        key = serialization.load_pem_public_key(public_key_pem.encode())
        if not isinstance(key, RSAPublicKey):
            raise ValueError("the handshake key is not an RSA public key")
        self._key, self._iv = secrets.token_bytes(16), secrets.token_bytes(16)
        self.handshake_key = base64.b64encode(key.encrypt(self._key + self._iv, asymmetric_padding.PKCS1v15())).decode()
        self.token: str | None = None

    def decrypt(self, text: str) -> bytes:
        decryptor = self._cipher().decryptor()
        unpadder = padding.PKCS7(128).unpadder()
        return unpadder.update(decryptor.update(base64.b64decode(text)) + decryptor.finalize()) + unpadder.finalize()

    def encrypt(self, plain: bytes) -> str:
        padder = padding.PKCS7(128).padder()
        encryptor = self._cipher().encryptor()
        return base64.b64encode(
            encryptor.update(padder.update(plain) + padder.finalize()) + encryptor.finalize()
        ).decode()

    def log_in(self, params: dict[str, Any], username: str, password: str) -> bool:
        """Whether ``login_device`` carries this plug's account; then the session holds a token."""
        expected = {"username": _b64_sha1(username)}
        expected |= {"password2": _b64_sha1(password)} if "password2" in params else {"password": _b64(password)}
        if all(isinstance(params.get(k), str) and hmac.compare_digest(params[k], v) for k, v in expected.items()):
            self.token = secrets.token_hex(16).upper()
            return True
        return False

    def _cipher(self) -> Cipher[modes.CBC]:
        return Cipher(algorithms.AES(self._key), modes.CBC(self._iv))


def _b64(text: str) -> str:
    return base64.b64encode(text.encode()).decode()


def _b64_sha1(text: str) -> str:
    return _b64(hashlib.sha1(text.encode()).hexdigest())  # noqa: S324 - the protocol's choice
