"""How long a party's TLS identity lasts: the CA it trusts and its own certificate.

When the CA expires every party drops off the bus at once, and a party
whose certificate expired cannot reconnect after its next link loss, so
both are said well before: by the daemon, in its log and status, by
``luvd status``, and in the reason a client that cannot connect gets.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Final

from luvd.config import TlsConfig

#: Warn this long before the CA or a party's own certificate expires.
EXPIRY_WARNING_DAYS: Final = 30


def expiry_warnings(
    tls: TlsConfig | None, *, now: dt.datetime | None = None, within_days: int = EXPIRY_WARNING_DAYS
) -> list[str]:
    """What of ``tls`` ends within ``within_days`` (or has ended); a file that cannot be read is said too."""
    if tls is None:
        return []
    # Here, not at the top: only daemons and failing clients look, and a robot's client starts faster without it.
    from cryptography import x509

    now = now or dt.datetime.now(dt.UTC)
    out: list[str] = []
    for what, path in (("the CA", tls.root_ca), ("this party's certificate", tls.certificate)):
        if path is None:
            continue
        try:
            cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
        except (OSError, ValueError) as exc:
            out.append(f"{what} {path} cannot be read: {exc}")
            continue
        ends = cert.not_valid_after_utc
        left = (ends - now).total_seconds() / 86400
        if left <= within_days:
            when = f"expired on {ends:%Y-%m-%d}" if left < 0 else f"expires on {ends:%Y-%m-%d}, in {left:.0f} days"
            fix = "make a new CA and replace every party's files" if what == "the CA" else "rerun luvd certs for it"
            out.append(f"{what} {path} {when}: {fix}")
    return out
