from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from cryptography import x509

from luvd.bus.certs import Party, issue
from luvd.bus.identity import expiry_warnings
from luvd.config import TlsConfig

PARTIES = [Party("daemon", "sim")]


def not_after(path: Path) -> Any:
    return x509.load_pem_x509_certificate(path.read_bytes()).not_valid_after_utc


def test_expiry_warnings_name_the_ca_or_the_certificate_that_ends_within_30_days(tmp_path: Path) -> None:
    long = issue(tmp_path / "long", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:1])
    cert, key = long.files["daemon-sim"]
    assert expiry_warnings(TlsConfig(root_ca=str(long.ca), certificate=str(cert), private_key=str(key))) == []
    assert expiry_warnings(None) == []
    short = issue(tmp_path / "short", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:1], days=10, ca_days=20)
    cert, key = short.files["daemon-sim"]
    tls = TlsConfig(root_ca=str(short.ca), certificate=str(cert), private_key=str(key))
    ca, own = expiry_warnings(tls)
    assert ca.startswith(f"the CA {short.ca} expires on") and "in 20 days" in ca and "new CA" in ca
    assert own.startswith(f"this party's certificate {cert} expires on") and "in 10 days" in own
    later = expiry_warnings(tls, now=not_after(short.ca) + dt.timedelta(days=1))
    assert all("expired on" in w for w in later) and len(later) == 2
    (missing,) = expiry_warnings(TlsConfig(root_ca=str(tmp_path / "nope.pem")))
    assert "cannot be read" in missing
