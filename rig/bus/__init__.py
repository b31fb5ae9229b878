"""The bus room: zenoh sessions and what travels on them.

``wire`` is the format (protobuf messages, topics, schemas; no sockets); ``session`` opens
sessions and declares publishers, subscribers and queryables; ``liveliness`` says who is on
the bus (tokens, the claim to a rig id, links to routers); ``sender`` puts without holding
up a paced caller; ``stop`` is how a node is told to stop. The names of ``session``,
``liveliness``, ``sender`` and ``stop`` are this package's, so that ``from rig import bus``
reads ``bus.open_session``, ``bus.Claim``, ``bus.StopFlag``.
"""

from rig.bus.liveliness import CLAIM_WAIT_S, Claim, RouterLinks, Uplink, token, watch_liveliness  # noqa: F401
from rig.bus.sender import GIL_SWITCH_S, Sender, quick_gil_handoff  # noqa: F401
from rig.bus.session import (  # noqa: F401
    DEFAULT_ENDPOINT, INBOX_BYTES, KEEP_ALIVE, LEASE_MS, MAX_MESSAGE_BYTES, RECONNECT_RETRY, REJOIN_S,
    BusError, Inbox, answer, data_publisher, encoding, key_filter, lease_s, listen,
    listens_beyond_loopback, load_zenoh_config, node_session, open_session, put, query, query_all,
    schema_of, serve, serve_later, wait_for_subscribers,
)
from rig.bus.stop import StopFlag, exit_code, stop_on_signals  # noqa: F401
