"""The bus every part of a rig talks over.

:mod:`.session` holds Zenoh sessions and their asyncio bridges, :mod:`.certs`
the TLS identities of a multi-host rig, and :mod:`.router` the router that
carries it. The names most programs need are here.
"""

from luvd.bus.session import (
    CLIENT_CONNECT_TIMEOUT_MS,
    CLIENT_SHARED_MEMORY_MIB,
    Bus,
    Inbox,
    Message,
    Payload,
    Retained,
    RetainingPublisher,
    client_config,
    finite_connect,
    reaching,
    zenoh_config,
)

__all__ = [
    "CLIENT_CONNECT_TIMEOUT_MS",
    "CLIENT_SHARED_MEMORY_MIB",
    "Bus",
    "Inbox",
    "Message",
    "Payload",
    "Retained",
    "RetainingPublisher",
    "client_config",
    "finite_connect",
    "reaching",
    "zenoh_config",
]
