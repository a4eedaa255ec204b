"""KLAP v2 as a plug speaks it: a two-step handshake, then signed AES-CBC requests over HTTP.

The client proves it knows the credentials without sending them, and so
does the plug: both hold ``auth = sha256(sha1(username) + sha1(password))``.

1. ``POST /app/handshake1`` carries the client's 16-byte seed; the plug
   answers its own seed and ``sha256(client + plug + auth)``, and a session
   cookie. A client whose hash differs has the wrong credentials.
2. ``POST /app/handshake2`` carries ``sha256(plug + client + auth)``: now the
   plug knows the client holds them too.
3. ``POST /app/request?seq=N`` carries ``signature + ciphertext``. Key, IV
   and signing key are derived from both seeds and ``auth``; the last four
   bytes of the IV are the sequence number, which the client raises on every
   request. The answer is encrypted and signed with the request's ``seq``.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from cryptography.hazmat.primitives import padding
from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

SEED_BYTES = 16
_SIGNATURE_BYTES = 32


class KlapError(Exception):
    """A request that is not a KLAP message of this session: a bad signature, length or padding."""


def auth_hash(username: str, password: str) -> bytes:
    return _sha256(_sha1(username.encode()) + _sha1(password.encode()))


def _sha256(data: bytes) -> bytes:
    return hashlib.sha256(data).digest()


def _sha1(data: bytes) -> bytes:
    return hashlib.sha1(data).digest()  # noqa: S324 - the protocol's choice, not ours


class KlapSession:
    """One client's session, from its first handshake on."""

    def __init__(self, client_seed: bytes, auth: bytes, plug_seed: bytes | None = None) -> None:
        if len(client_seed) != SEED_BYTES:
            raise KlapError(f"handshake1 carries a {SEED_BYTES}-byte seed, not {len(client_seed)} bytes")
        self.client_seed, self.plug_seed = client_seed, plug_seed or secrets.token_bytes(SEED_BYTES)
        self._auth = auth
        self.confirmed = False
        both = client_seed + self.plug_seed + auth
        self._key = _sha256(b"lsk" + both)[:16]
        iv = _sha256(b"iv" + both)
        self._iv, self.seq = iv[:12], int.from_bytes(iv[-4:], "big", signed=True)
        self._sign_key = _sha256(b"ldk" + both)[:28]

    def handshake1_reply(self) -> bytes:
        """The plug's seed and its proof of the credentials."""
        return self.plug_seed + _sha256(self.client_seed + self.plug_seed + self._auth)

    def confirm(self, proof: bytes) -> bool:
        """Handshake 2: whether the client proved it holds the credentials."""
        self.confirmed = hmac.compare_digest(proof, _sha256(self.plug_seed + self.client_seed + self._auth))
        return self.confirmed

    def decrypt(self, seq: int, message: bytes) -> bytes:
        """The plaintext of a request sent with ``seq``."""
        body = message[_SIGNATURE_BYTES:]
        if len(body) < 16 or len(body) % 16:
            raise KlapError(f"a request of {len(message)} bytes is not a signature and whole AES blocks")
        if not hmac.compare_digest(message[:_SIGNATURE_BYTES], self._sign(seq, body)):
            raise KlapError(f"the request with seq {seq} is not signed with this session's key")
        decryptor = self._cipher(seq).decryptor()
        unpadder = padding.PKCS7(128).unpadder()
        try:
            return unpadder.update(decryptor.update(body) + decryptor.finalize()) + unpadder.finalize()
        except ValueError as exc:
            raise KlapError(f"the request with seq {seq} has bad padding") from exc

    def encrypt(self, seq: int, plain: bytes) -> bytes:
        """The answer to the request sent with ``seq``."""
        padder = padding.PKCS7(128).padder()
        encryptor = self._cipher(seq).encryptor()
        body = encryptor.update(padder.update(plain) + padder.finalize()) + encryptor.finalize()
        return self._sign(seq, body) + body

    def _cipher(self, seq: int) -> Cipher[modes.CBC]:
        return Cipher(algorithms.AES(self._key), modes.CBC(self._iv + seq.to_bytes(4, "big", signed=True)))

    def _sign(self, seq: int, body: bytes) -> bytes:
        return _sha256(self._sign_key + seq.to_bytes(4, "big", signed=True) + body)
