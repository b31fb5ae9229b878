"""The bus room: zenoh sessions and what travels on them.

``wire`` is the format (protobuf messages, topics, schemas; no sockets); ``session`` opens
sessions and declares publishers, subscribers and queryables; ``liveliness`` says who is on
the bus (tokens, the claim to a rig id, links to routers); ``sender`` puts without holding
up a paced caller; ``stop`` is how a node is told to stop. The names of ``session``,
``liveliness``, ``sender`` and ``stop`` are this package's, so that ``from rig import bus``
reads ``bus.open_session``, ``bus.Claim``, ``bus.StopFlag``. They load on first use: the
offline commands, which need ``wire`` only, do not import zenoh.
"""

from __future__ import annotations

_NAMES = {
    "session": ("DEFAULT_ENDPOINT", "INBOX_BYTES", "KEEP_ALIVE", "LEASE_MS", "MAX_MESSAGE_BYTES",
                "RECONNECT_RETRY", "REJOIN_S", "BusError", "Inbox", "answer", "data_publisher", "encoding",
                "key_filter", "lease_s", "listen", "listens_beyond_loopback", "load_zenoh_config",
                "node_session", "open_session", "put", "query", "query_all", "schema_of", "serve",
                "serve_later", "wait_for_subscribers"),
    "liveliness": ("CLAIM_WAIT_S", "Claim", "RouterLinks", "Uplink", "token", "watch_liveliness"),
    "sender": ("GIL_SWITCH_S", "Sender", "quick_gil_handoff"),
    "stop": ("StopFlag", "exit_code", "stop_on_signals"),
}


def __getattr__(name: str):
    mod = name if name in _NAMES else next((m for m, names in _NAMES.items() if name in names), None)
    if mod is None:
        raise AttributeError(f"module 'rig.bus' has no attribute '{name}'")
    import rig.bus.liveliness
    import rig.bus.sender
    import rig.bus.session
    import rig.bus.stop  # noqa: F401  (each import sets its module as this package's attribute)

    module = globals()[mod]
    value = module if name == mod else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_NAMES, *(n for names in _NAMES.values() for n in names)})
