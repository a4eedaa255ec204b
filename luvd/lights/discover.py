"""``luvd plugs discover``: which protocol, transport and port one plug speaks, as a ``[lights.NAME]`` block to paste.

Discovery goes to the one host named, never to a broadcast address:
python-kasa's single-host discovery asks it on UDP 9999 (the legacy IOT
plugs, or ``--port``) and 20002 (SMART plugs), and the answer names the
device family, the encryption, KLAP's login version and the HTTP port.
Nothing is switched; with an account, the plug is also read once, to say
whether it accepts the account. A strip's answer lists its sockets, one of
which each light on it names as its ``outlet``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from typing import Any

import kasa

from luvd.commands import Subcommands


class UnsupportedPlug(LookupError):
    """The plug answered, in a way luvd cannot drive: an encryption such as TPAP, or a device python-kasa lacks."""


#: python-kasa's encryption names, as a rig file writes them.
_ENCRYPTIONS = {"XOR": "xor", "KLAP": "klap", "AES": "aes"}


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("plugs", help="set up real plugs")
    plugs = s.add_subparsers(metavar="COMMAND", required=True)
    d = plugs.add_parser(
        "discover",
        help="find one plug's protocol, encryption and port (asks that host only; switches nothing)",
    )
    d.add_argument("--host", required=True, help="the plug's address")
    d.add_argument("--port", type=int, default=None, help="a legacy (IOT) plug's port, if not 9999")
    d.add_argument("--username", default=None, help="the plug's account (Kasa or Tapo app login), to check it")
    d.add_argument("--password", default=None, help="its password")
    d.add_argument("--name", default="uv", help="the light's name in the block printed (default uv)")
    d.add_argument("--role", choices=("uv", "white"), default="uv", help="which lamps it switches (default uv)")
    d.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer (default 5)")
    d.add_argument("--json", action="store_true", help="print what was found as JSON")
    d.set_defaults(run=_discover)


async def discover(
    host: str,
    *,
    port: int | None = None,
    username: str | None = None,
    password: str | None = None,
    timeout: float = 5.0,
) -> dict[str, Any]:
    """What the plug at ``host`` says of itself: the rig file's keys, its model, and whether it took the account."""
    credentials = kasa.Credentials(username, password or "") if username else None
    try:
        device = await kasa.Discover.discover_single(
            host,
            port=port,
            discovery_timeout=max(1, math.ceil(timeout)),
            timeout=max(1, math.ceil(timeout)),
            credentials=credentials,
        )
    except TimeoutError:
        raise LookupError(
            f"no plug answered discovery at {host} within {timeout:.0f} s (UDP 9999 and 20002): is it powered, "
            "on this network, and is the address right? A plug behind NAT needs its ports forwarded"
        ) from None
    except kasa.UnsupportedDeviceError as exc:
        raise UnsupportedPlug(f"{host} answered, but python-kasa cannot drive it: {exc}") from None
    if device is None:
        raise LookupError(f"{host} answered discovery but is no plug python-kasa knows")
    connection = device.config.connection_type
    family = connection.device_family.value
    encryption = _ENCRYPTIONS.get(connection.encryption_type.value)
    found: dict[str, Any] = {
        "protocol": "smart" if family.startswith("SMART.") else "iot",
        "host": host,
        "port": connection.http_port or device.config.port_override or 9999,
        "encryption": encryption,
        "login_version": connection.login_version,
        "family": family,
        "model": getattr(device, "model", None),
        "account": None,
        # A strip's sockets, from its sysinfo: each light on it names one as its outlet.
        "outlets": [child.get("alias") for child in getattr(device, "sys_info", {}).get("children") or []] or None,
    }
    if encryption is None:
        raise UnsupportedPlug(
            f"{host} is a {family} plug with encryption {connection.encryption_type.value}, which luvd cannot drive "
            "yet (python-kasa suggests: update python-kasa, or the plug's firmware may need the app's local control)"
        )
    try:
        if credentials is not None:
            try:
                async with asyncio.timeout(timeout * 2):
                    await device.update()  # reads only
                found["account"] = "accepted"
                found["model"] = device.model
            except kasa.AuthenticationError:
                found["account"] = "refused"
    finally:
        await device.disconnect()
    return found


def rig_block(found: dict[str, Any], *, name: str, role: str, username: str | None) -> str:
    """The ``[lights.NAME]`` TOML for what :func:`discover` found."""
    lines = [f"[lights.{name}]", f'role = "{role}"', f'protocol = "{found["protocol"]}"', f'host = "{found["host"]}"']
    lines.append(f"port = {found['port']}")
    if found.get("outlets"):
        names = ", ".join(f"{i} {alias!r}" for i, alias in enumerate(found["outlets"]))
        lines.append(f"outlet = 0  # the socket this light's lamps are plugged into: {names}")
    lines.append(f'encryption = "{found["encryption"]}"')
    if found["login_version"] is not None:
        lines.append(f"login_version = {found['login_version']}")
    if found["encryption"] != "xor":
        lines.append(f'username = "{username or "the Kasa or Tapo app login"}"')
        lines.append('password_env = "LUVD_PLUG_PASSWORD"  # or password_file = "/etc/luvd/plug-password" (chmod 600)')
    return "\n".join(lines)


async def _discover(args: argparse.Namespace) -> int:
    try:
        found = await discover(
            args.host, port=args.port, username=args.username, password=args.password, timeout=args.timeout
        )
    except (LookupError, kasa.KasaException) as exc:
        print(f"luvd plugs discover: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(found, indent=2))
    else:
        account = {"accepted": "; the account is accepted", "refused": "; it REFUSES this account", None: ""}
        print(f"# {found['model'] or found['family']} at {found['host']}{account[found['account']]}")
        print(rig_block(found, name=args.name, role=args.role, username=args.username))
    return 0 if found["account"] != "refused" else 1
